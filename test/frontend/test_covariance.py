"""Pose covariance from the estimate: it follows the BA's information, grows along the path, and
converts to REP 103/105's parent-frame form correctly."""
import numpy as np
import pytest

from sginit_ros.config import FrontendConfig
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.frontend import covariance as cov
from sginit_ros.frontend.vo import VisualOdometry
from sginit_ros.geometry.lie import se3_exp

import torch


@pytest.fixture(scope="module")
def run():
    src = SyntheticSource("urban", frames=40, seed=101, size=(96, 320))
    vo = VisualOdometry(FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2))
    return vo, [vo.track(f) for f in src]


def test_tracked_frames_carry_a_covariance_that_follows_the_estimate(run):
    vo, results = run
    tracked = [r for r in results if r.status.value == "tracking"]
    assert tracked and all(r.covariance is not None and r.relative_covariance is not None for r in tracked)
    for r in tracked:
        c = r.covariance
        assert np.allclose(c, c.T, atol=1e-12 * np.abs(c).max()) and np.linalg.eigvalsh(c).min() > -1e-12
    position = [float(np.trace(cov.ros_pose_covariance(r.T_world_cam, r.covariance)[:3, :3])) for r in tracked]
    assert len(set(np.round(position, 12))) > len(tracked) // 2  # not a constant chosen by state
    kf = [vo.keyframes[k] for k in sorted(vo.keyframes) if vo.keyframes[k].cov_world is not None]
    traces = [float(np.trace(k.cov_world[:3, :3])) for k in kf]
    assert len(kf) >= 8 and all(b >= a - 1e-15 for a, b in zip(traces, traces[1:]))  # dead reckoning grows
    assert traces[-1] > traces[len(traces) // 2] > 0
    # the scale walk: every step since the first keyframe's, weighed by its sigma
    assert kf[-1].scale_walk.weight >= (len(kf) - 1) * vo.cfg.covariance_scale_sigma ** 2 > 0
    # a frame's own part is the smaller one: it rides on its keyframe's
    r = tracked[-1]
    assert np.trace(r.relative_covariance) < np.trace(r.covariance)


def test_less_information_means_more_covariance():
    info = np.diag([4.0, 4, 4, 9, 9, 9])
    c1 = cov.block_covariance(np.kron(np.eye(2), info), 1, 1.0)
    c2 = cov.block_covariance(np.kron(np.eye(2), info / 4), 1, 1.0)
    assert np.allclose(c1, np.linalg.inv(info)) and np.allclose(c2, 4 * c1)
    assert np.allclose(cov.block_covariance(np.kron(np.eye(2), info), 1, 2.0), 4 * c1)  # flow_sigma^2


def test_parent_frame_conversion_matches_perturbed_poses():
    """Sampled left perturbations of T_world_cam in the world frame, measured as ROS does (position in
    the parent frame, rotation about its axes), have the covariance ros_pose_covariance says."""
    rng = np.random.default_rng(0)
    T = se3_exp(torch.tensor([3.0, -1.0, 2.0, 0.2, -0.4, 0.1], dtype=torch.float64)).numpy()
    A = rng.standard_normal((6, 6)) * 0.01
    C = A @ A.T
    xi = rng.multivariate_normal(np.zeros(6), C, 20000)
    from scipy.spatial.transform import Rotation

    samples = []
    for x in xi:
        Tp = se3_exp(torch.from_numpy(x)).numpy() @ T
        dphi = Rotation.from_matrix(Tp[:3, :3] @ T[:3, :3].T).as_rotvec()
        samples.append(np.concatenate([Tp[:3, 3] - T[:3, 3], dphi]))
    empirical = np.cov(np.array(samples).T)
    def off(a):  # relative; 20,000 samples leave about 1% of sampling noise
        return np.linalg.norm(a - empirical) / np.linalg.norm(empirical)
    assert off(cov.ros_pose_covariance(T, C)) < 0.03
    assert off(C) > 0.3  # (the lever arm matters here)


def test_a_turning_step_drifts_more_in_scale():
    T = np.eye(4)
    turned = se3_exp(torch.tensor([0.0, 0, 1, 0, 0.1, 0], dtype=torch.float64)).numpy()
    assert cov.step_scale_sigma(T, T, 0.002, 0.2) == pytest.approx(0.002)
    assert cov.step_scale_sigma(T, turned, 0.002, 0.2) == pytest.approx(0.002 + 0.2 * 0.1)


def test_heading_drift_turns_about_the_new_camera_and_carries_later_poses_by_their_lever_arm():
    def pose(yaw_deg, x, z):
        T = np.eye(4)
        T[:3, :3] = se3_exp(torch.tensor([0, 0, 0, 0, np.radians(yaw_deg), 0], dtype=torch.float64)).numpy()[:3, :3]
        T[:3, 3] = [x, 0.0, z]
        return T

    before, after, later = pose(0, 5.0, 20.0), pose(10, 6.0, 21.0), pose(10, 9.0, 30.0)
    assert np.allclose(cov.step_heading_covariance(before, pose(0, 5.0, 25.0), 0.2), 0)  # a straight step
    C = cov.step_heading_covariance(before, after, 0.2)
    sigma = 0.2 * np.radians(10)
    assert np.allclose(np.diag(C[3:, 3:]), sigma ** 2)
    assert np.allclose(cov.ros_pose_covariance(after, C)[:3, :3], 0, atol=1e-12)  # its own centre stays
    # a later pose carries the same perturbation: its position moves with the lever arm since `after`
    arm = later[:3, 3] - after[:3, 3]
    pos = cov.ros_pose_covariance(later, C)[:3, :3]
    expected = sigma ** 2 * (np.dot(arm, arm) * np.eye(3) - np.outer(arm, arm))  # var of phi x arm
    assert np.allclose(pos, expected)


def test_scale_walk_matches_a_path_whose_scale_drifts_and_keeps_it():
    """Each step's scale changes by eps for the rest of the path (1 + eps products, sampled): the
    last position's spread is what ScaleWalk says, and it outgrows the steps' own drift."""
    rng = np.random.default_rng(1)
    path = np.cumsum(rng.standard_normal((12, 3)) * [1.0, 0.1, 1.0] + [0.0, 0.0, 2.0], axis=0)
    sigma = 0.02
    eps = rng.standard_normal((20000, len(path) - 1)) * sigma
    scale = np.cumprod(1 + eps, axis=1)  # the map's scale during each step
    drifted = path[0] + np.einsum("ns,sd->nd", scale, np.diff(path, axis=0))
    empirical = np.cov((drifted - path[-1]).T)
    walk = cov.ScaleWalk()
    for start in path[:-1]:
        walk = walk.after_step(start, sigma)
    C = walk.covariance(path[-1])
    assert np.allclose(C[3:], 0) and np.allclose(C[:, 3:], 0)  # it turns nothing
    assert np.linalg.norm(C[:3, :3] - empirical) / np.linalg.norm(empirical) < 0.03
    steps_alone = sum(cov.step_scale_covariance(a, b, sigma) for a, b in zip(path[:-1], path[1:]))
    assert np.trace(C) > 3 * np.trace(steps_alone)
