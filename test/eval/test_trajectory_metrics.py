"""ATE as evo computes it, on evo's own stored results."""
import json
import zipfile

import numpy as np
import pytest

from sginit_ros.data.trajectory_io import read_kitti_poses
from sginit_ros.eval.trajectory_metrics import evaluate_files, trajectory_errors


def _stored_rmse(shared_data, name):
    with zipfile.ZipFile(shared_data / "evo_traj" / "res_files" / name) as z:
        return json.loads(z.read("stats.json"))["rmse"]


@pytest.mark.parametrize("est,zipname", [("KITTI_00_ORB.txt", "orb_ape.zip"), ("KITTI_00_SPTAM.txt", "sptam_ape.zip")])
def test_se3_ate_equals_evo_stored_results(shared_data, est, zipname):
    d = shared_data / "evo_traj"
    out = evaluate_files(d / "KITTI_00_gt.txt", d / est, "kitti")
    assert out["ate_se3"] == pytest.approx(_stored_rmse(shared_data, zipname), abs=1e-4)
    assert out["ate_sim3"] <= out["ate_se3"] + 1e-9  # a scale can only help
    assert out["rpe_10m"] is not None and out["rpe_10m"] > 0


def test_orb_kitti00_figure(shared_data):
    d = shared_data / "evo_traj"
    assert evaluate_files(d / "KITTI_00_gt.txt", d / "KITTI_00_ORB.txt", "kitti")["ate_se3"] == pytest.approx(1.3034, abs=5e-5)


def test_tum_monocular_needs_sim3(shared_data):
    d = shared_data / "evo_traj"
    out = evaluate_files(d / "freiburg1_xyz-groundtruth.txt", d / "freiburg1_xyz-ORB_kf_mono.txt", "tum")
    assert out["frames"] > 10
    assert out["ate_sim3"] < 0.5 * out["ate_se3"]


def test_scale_only_ate_of_a_constant_speed_line(kitti_seq_a):
    gt = read_kitti_poses(kitti_seq_a / "poses.txt")
    est = np.tile(np.eye(4), (len(gt), 1, 1))
    est[:, 2, 3] = np.arange(len(gt)) * 0.37  # any speed: the scale is aligned away
    out = trajectory_errors(gt, est)
    assert out["ate"] == pytest.approx(0.93, abs=0.01)  # the figure in ../shared/data/README.md


def test_exact_estimate_up_to_similarity_has_zero_error(kitti_seq_a):
    gt = read_kitti_poses(kitti_seq_a / "poses.txt")
    est = gt.copy()
    est[:, :3, 3] = 0.2 * gt[:, :3, 3]
    out = trajectory_errors(gt, est)
    assert out["ate"] < 1e-9 and out["ate_sim3"] < 1e-9
    with pytest.raises(ValueError, match="differ in length"):
        trajectory_errors(gt, est[:-1])


def test_true_step_lengths_separate_scale_drift_from_direction_error(kitti_seq_a):
    gt = read_kitti_poses(kitti_seq_a / "poses.txt")
    steps = np.diff(gt[:, :3, 3], axis=0)
    # scale drift only: every step 1x -> 1.5x as long as it should be, directions exact
    drift = gt.copy()
    drift[1:, :3, 3] = gt[0, :3, 3] + np.cumsum(steps * np.linspace(1.0, 1.5, len(steps))[:, None], axis=0)
    out = trajectory_errors(gt, drift)
    assert out["ate_sim3"] > 0.5 and out["ate_sim3_true_step_lengths"] < 1e-6
    # direction error only: each step turned sideways, lengths exact: nothing to take away
    rng = np.random.default_rng(0)
    bent = steps + np.cross(steps, [0.0, 1.0, 0.0]) * rng.uniform(-0.1, 0.1, (len(steps), 1))
    bent *= (np.linalg.norm(steps, axis=1) / np.linalg.norm(bent, axis=1))[:, None]
    wobble = gt.copy()
    wobble[1:, :3, 3] = gt[0, :3, 3] + np.cumsum(bent, axis=0)
    out = trajectory_errors(gt, wobble)
    assert out["ate_sim3"] > 0.05
    assert out["ate_sim3_true_step_lengths"] == pytest.approx(out["ate_sim3"], rel=1e-6)
