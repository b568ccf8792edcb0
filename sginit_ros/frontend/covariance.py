"""Pose covariance from the estimate, as Odometry publishes it.

The BA's pose system (the Schur complement over depths, gauge poses left out) is the
information the flows give on the free poses, in units of one unit-weight flow residual.
A new keyframe's relative covariance is its block's inverse (the others held: its uncertainty
against the keyframes it is tied to) times flow_sigma_px^2, the flow's noise per unit weight.
A monocular map's scale also drifts, which the window's flows barely see: each step adds
scale_sigma (relative) of its length along its direction; and its heading drifts where it turns,
which the window's flows see no better: each step adds heading_sigma of its rotation angle, as a
rotation about the new camera (every later pose carries it, with the lever arm of the path since).
Keyframe covariances accumulate
along the path (dead reckoning: an error in an older pose carries every newer one with it),
and a frame between keyframes adds its motion-only BA's relative covariance to its keyframe's.

Conventions: covariances here are of a left perturbation of T_world_cam in the world (map)
frame, tangent (tau, phi), map units. ROS wants the pose's position in the parent frame and
its rotation about the parent's fixed axes (REP 103/105): `ros_pose_covariance`."""
from __future__ import annotations

import numpy as np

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


def step_scale_covariance(t_from: np.ndarray, t_to: np.ndarray, scale_sigma: float) -> np.ndarray:
    """The scale drift of one step: scale_sigma of its length, along it (world frame)."""
    d = np.asarray(t_to, dtype=np.float64) - np.asarray(t_from, dtype=np.float64)
    out = np.zeros((6, 6))
    out[:3, :3] = scale_sigma ** 2 * np.outer(d, d)
    return out


def step_heading_covariance(T_from: np.ndarray, T_to: np.ndarray, heading_sigma: float) -> np.ndarray:
    """The rotation drift of one step: heading_sigma of its rotation angle, about T_to's camera centre
    (a world-frame left perturbation (p x phi, phi), which leaves T_to's own position unmoved)."""
    R = T_from[:3, :3].T @ T_to[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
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
