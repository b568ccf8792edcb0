import numpy as np
import torch

from sginit_ros.data.frame import resize_frame
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.geometry.lie import so3_exp
from sginit_ros.training.epipolar import consecutive_rotations, mirror_rotations
from sginit_ros.training.losses import rotation_loss
from sginit_ros.eval.pose_metrics import rotation_angle_deg


def test_two_view_rotations_of_a_turning_drive_match_ground_truth():
    src = SyntheticSource("turns", frames=12, seed=1, size=(96, 320))
    frames = [resize_frame(f, (96, 320)) for f in src]
    rot, valid = consecutive_rotations(np.stack([f.image for f in frames]), frames[0].K)
    assert valid.mean() > 0.8
    gt = src.gt_poses
    errors, turns = [], []
    for t in np.flatnonzero(valid):
        R_gt = (np.linalg.inv(gt[t + 1]) @ gt[t])[:3, :3]  # T_{t+1,t}
        R = so3_exp(torch.from_numpy(rot[t]).double()).numpy()
        errors.append(rotation_angle_deg(R_gt.T @ R))
        turns.append(rotation_angle_deg(R_gt))
    errors, turns = np.array(errors), np.array(turns)
    turning = turns > 2.0
    assert turning.sum() >= 5  # the drive really turns (4.5 deg a frame)
    # noisy (single frames are off by up to 4 deg) but far better than no rotation at all
    assert np.median(errors[turning]) < 0.3 * np.median(turns[turning]), (errors, turns)


def test_rotation_loss_is_the_mean_angle_over_valid_pairs_and_mirroring_reverses_turns():
    ref = torch.tensor([[0.0, 0.05, 0.0], [0.0, -0.02, 0.01]], dtype=torch.float64)
    exact = so3_exp(ref)
    assert float(rotation_loss(exact, ref, torch.tensor([True, True]))) < 2e-3
    off = so3_exp(torch.tensor([[0.0, 0.15, 0.0], [0.3, 0.0, 0.0]], dtype=torch.float64))
    # only the first pair counts: 0.1 rad off
    assert abs(float(rotation_loss(off, ref, torch.tensor([True, False]))) - 0.1) < 1e-3
    assert float(rotation_loss(off, ref, torch.tensor([False, False]))) == 0.0
    # a left turn mirrored left-right is a right turn: yaw and roll flip sign, pitch stays
    assert torch.equal(mirror_rotations(torch.tensor([[0.1, 0.2, 0.3]])), torch.tensor([[0.1, -0.2, -0.3]]))
