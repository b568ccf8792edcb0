"""Pose covariance from the estimate, as Odometry publishes it.

The BA's pose system (the Schur complement over depths, gauge poses left out) is the
information the flows give on the free poses, in units of one unit-weight flow residual.
A new keyframe's relative covariance is its block's inverse (the others held: its uncertainty
against the keyframes it is tied to) times flow_sigma_px^2, the flow's noise per unit weight.
A monocular map's scale also drifts, which the window's flows barely see, and it keeps what it
drifted to: each keyframe step rescales everything after it about the step's start by a relative
scale_sigma, and turn_sigma more per radian the step turns (where the view turns over, the scale
rests on points just seen). That is a random walk of
the map's scale (`ScaleWalk`): a pose's position error from it grows with its lever arm to every
step's start, faster than the path's length. And the map's heading drifts where it turns,
which the window's flows see no better: each step adds heading_sigma of its rotation angle, as a
rotation about the new camera (every later pose carries it, with the lever arm of the path since).
Keyframe covariances accumulate
along the path (dead reckoning: an error in an older pose carries every newer one with it),
and a frame between keyframes adds its motion-only BA's relative covariance to its keyframe's.

Conventions: covariances here are of a left perturbation of T_world_cam in the world (map)
frame, tangent (tau, phi), map units. ROS wants the pose's position in the parent frame and
its rotation about the parent's fixed axes (REP 103/105): `ros_pose_covariance`."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sginit_ros.eval.pose_metrics import rotation_angle_deg

UNCERTAIN_VAR = 1e3  # what a pose without information gets (initialising, lost)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """6x6 adjoint of SE(3) for (tau, phi): exp(Ad(T) xi) = T exp(xi) T^-1."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[:3, 3:] = _skew(t) @ R
    A[3:, 3:] = R
    return A


def block_covariance(information: np.ndarray, m: int, flow_sigma_px: float) -> np.ndarray:
    """flow_sigma^2 times the inverse of pose m's 6x6 block of a pose system (the pose's uncertainty
    with the other poses held)."""
    block = information[6 * m:6 * m + 6, 6 * m:6 * m + 6]
    block = 0.5 * (block + block.T) + 1e-12 * np.eye(6) * max(1.0, float(np.trace(block)) / 6)
    return flow_sigma_px ** 2 * np.linalg.inv(block)


def camera_to_world(T_world_cam: np.ndarray, cov_cam: np.ndarray) -> np.ndarray:
    """A covariance of a left perturbation of the camera's G = T_cam_world (the BA's variables) as one of
    a left perturbation of T_world_cam in the world frame: inv(exp(xi) G) = exp(-Ad(T_world_cam) xi) T."""
    A = adjoint(T_world_cam)
    return A @ cov_cam @ A.T


@dataclass(frozen=True)
class ScaleWalk:
    """The map's scale random walk up to a keyframe: the start points c of the keyframe steps before
    it, each a centre about which the map's scale changed by a relative sigma for all that follows.
    Kept as sigma^2-weighted moments, so any pose p gets sum sigma^2 (p - c)(p - c)^T in O(1)."""
    weight: float = 0.0  # sum of sigma^2
    total: np.ndarray = field(default_factory=lambda: np.zeros(3))  # sum of sigma^2 c
    outer: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # sum of sigma^2 c c^T

    def after_step(self, start: np.ndarray, sigma: float) -> "ScaleWalk":
        c, v = np.asarray(start, dtype=np.float64), sigma * sigma
        return ScaleWalk(self.weight + v, self.total + v * c, self.outer + v * np.outer(c, c))

    def covariance(self, position: np.ndarray) -> np.ndarray:
        """6x6 world-frame covariance of a pose at `position` from the walk: a rescale by eps about c
        moves it by eps (p - c) and turns nothing."""
        p = np.asarray(position, dtype=np.float64)
        pc = np.outer(p, self.total)
        out = np.zeros((6, 6))
        out[:3, :3] = self.weight * np.outer(p, p) - pc - pc.T + self.outer
        return out


def step_scale_sigma(T_from: np.ndarray, T_to: np.ndarray, scale_sigma: float, turn_sigma: float) -> float:
    """A keyframe step's relative scale change: scale_sigma, and turn_sigma per radian it turns."""
    return scale_sigma + turn_sigma * rotation_angle(T_from, T_to)


def step_scale_covariance(t_from: np.ndarray, t_to: np.ndarray, sigma: float) -> np.ndarray:
    """A step's own scale drift (a walk of that one step): sigma of its length, along it."""
    return ScaleWalk().after_step(t_from, sigma).covariance(t_to)


def rotation_angle(T_from: np.ndarray, T_to: np.ndarray) -> float:
    """The step's rotation angle, radians."""
    return float(np.radians(rotation_angle_deg(T_from[:3, :3].T @ T_to[:3, :3])))


def step_heading_covariance(T_from: np.ndarray, T_to: np.ndarray, heading_sigma: float) -> np.ndarray:
    """The rotation drift of one step: heading_sigma of its rotation angle, about T_to's camera centre
    (a world-frame left perturbation (p x phi, phi), which leaves T_to's own position unmoved)."""
    angle = rotation_angle(T_from, T_to)
    J = np.vstack([_skew(T_to[:3, 3]), np.eye(3)])
    return (heading_sigma * angle) ** 2 * J @ J.T


def conjugated(cov_world: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """The covariance of X T X^-1 (the base's pose when T is the camera's, X = T_base_cam)."""
    A = adjoint(T_base_cam)
    return A @ cov_world @ A.T


def ros_pose_covariance(T: np.ndarray, cov_world: np.ndarray) -> np.ndarray:
    """6x6 (x, y, z, rotation about x, y, z) of T's position and orientation in the parent frame:
    a left perturbation exp(tau, phi) moves the position by tau + phi x p."""
    J = np.eye(6)
    J[:3, 3:] = -_skew(T[:3, 3])
    return J @ cov_world @ J.T


def uncertain() -> np.ndarray:
    return np.eye(6) * UNCERTAIN_VAR
