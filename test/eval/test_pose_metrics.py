import numpy as np
import pytest
import torch

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.eval.pose_metrics import evaluate_pose, relative_pose_errors


def _T(angle_deg=0.0, t=(0.0, 0.0, 1.0)):
    a = np.radians(angle_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = t
    return T


def test_pair_errors_measure_rotation_direction_and_scale():
    r = relative_pose_errors(_T(5.0, (0, 0, 1.0)), _T(2.0, (0.25, 0, 0)))
    assert r["rot_err_deg"] == pytest.approx(3.0) and r["rot_gt_deg"] == pytest.approx(5.0)
    assert r["dir_err_deg"] == pytest.approx(90.0) and r["scale"] == pytest.approx(4.0)
    assert relative_pose_errors(_T(1.0, (0, 0, 0)), _T()) is None  # a static camera has no direction


class _Replay:
    """Ground-truth motion scaled down 30x, shaped like Priors.relative_pose."""

    def __init__(self, source, scale=30.0):
        self.lookup = {source[i].image.tobytes(): i for i in range(len(source))}
        self.gt, self.scale = source.gt_poses, scale

    def relative_pose(self, a, b):
        out = []
        for x, y in zip(a, b):
            T = np.linalg.inv(self.gt[self.lookup[x.tobytes()]]) @ self.gt[self.lookup[y.tobytes()]]
            T[:3, 3] /= self.scale
            out.append(T)
        return torch.from_numpy(np.stack(out))


def test_a_perfect_posenet_scores_zero_error_and_reports_its_scale():
    src = SyntheticSource("turns", frames=8, seed=3, size=(64, 192))
    out = evaluate_pose(_Replay(src), src, stride=2)
    assert out["pairs"] == 4 and out["rot_err_deg"] < 1e-5 and out["dir_err_deg"] < 1e-3
    assert out["median_scale"] == pytest.approx(30.0) and out["scale_std_over_median"] < 1e-9
