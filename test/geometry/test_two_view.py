import numpy as np

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.geometry.flow import full_grid
from sginit_ros.geometry.two_view import relative_pose_from_flow
from sginit_ros.eval.pose_metrics import rotation_angle_deg
from test.frontend.true_flow import true_flow


def test_pose_from_a_noisy_flow_with_many_outliers_matches_the_true_motion():
    src = SyntheticSource("turns", frames=8, seed=3, size=(192, 640))
    a, b = 2, 5  # a keyframe-sized gap on a turning drive
    K = src[a].K
    T_b_a = np.linalg.inv(src.gt_poses[b]) @ src.gt_poses[a]
    xy = true_flow(src.depth(a), K, T_b_a)
    rng = np.random.default_rng(0)
    xy += rng.normal(0, 0.3, xy.shape).astype(np.float32)
    wrong = rng.random(xy.shape[:2]) < 0.4  # 40% confidently wrong matches (the photometric check passes them)
    xy[wrong] += rng.uniform(-15, 15, (int(wrong.sum()), 2)).astype(np.float32)
    h, w = xy.shape[:2]
    inside = (xy[..., 0] >= 0) & (xy[..., 0] <= w - 1) & (xy[..., 1] >= 0) & (xy[..., 1] <= h - 1)
    found = relative_pose_from_flow(xy, np.zeros((h, w), np.float32), inside, K)
    assert found is not None
    T, inliers = found
    assert inliers > 500
    # (the inliers' least-squares refinement matters: plain RANSAC, the best minimal sample's
    # model, was 0.07-0.19 deg and 0.4-0.8 deg off here over four noise seeds; USAC 0.006-0.03 and 0.02-0.13)
    assert rotation_angle_deg(T_b_a[:3, :3].T @ T[:3, :3]) < 0.05 < 0.01 * rotation_angle_deg(T_b_a[:3, :3])
    t_true = T_b_a[:3, 3] / np.linalg.norm(T_b_a[:3, 3])
    assert np.degrees(np.arccos(np.clip(t_true @ T[:3, 3], -1, 1))) < 0.3


def test_no_parallax_and_too_few_matches_give_no_pose():
    h, w = 96, 320
    K = np.array([[185.6, 0, 160], [0, 184.3, 48], [0, 0, 1]])
    still = full_grid(h, w).copy()
    ok = np.ones((h, w), bool)
    assert relative_pose_from_flow(still, np.zeros((h, w), np.float32), ok, K) is None
    moved = still + np.float32([5, 0])
    few = np.zeros((h, w), bool)
    few[:8, :8] = True  # one stride-8 sample
    assert relative_pose_from_flow(moved, np.zeros((h, w), np.float32), few, K) is None


def test_an_opencv_failure_gives_no_pose_instead_of_an_exception():
    # OpenCV raises cv2.error from inside findEssentialMat (seen on a degenerate sample of
    # fast seed 2); a malformed camera matrix reaches the same path on purpose
    h, w = 96, 320
    xy = full_grid(h, w) + np.float32([3.0, 1.0])
    assert relative_pose_from_flow(xy, np.zeros((h, w), np.float32), np.ones((h, w), bool), np.eye(2)) is None
