import json
import subprocess

import numpy as np
import pytest
import torch

from sginit_ros.data.rgbd_folder import RgbdFolder
from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint
from sginit_ros.eval.depth_metrics import depth_errors


def test_depth_errors_median_scaling_and_cap():
    rng = np.random.default_rng(0)
    gt = rng.uniform(2, 60, (20, 30))
    gt[0, :5] = 0  # no ground truth there
    perfect = depth_errors(gt, 0.25 * gt)  # right up to scale
    assert perfect["abs_rel"] < 1e-9 and perfect["delta1"] == 1.0 and abs(perfect["scale"] - 4) < 1e-9
    noisy = depth_errors(gt, gt * rng.uniform(0.8, 1.25, gt.shape))
    assert 0.05 < noisy["abs_rel"] < 0.15 and noisy["rmse"] > 0
    assert depth_errors(np.zeros((5, 5)), np.ones((5, 5))) is None
    with_nan = gt.copy()
    pred = gt.copy()
    pred[1, 1] = np.nan
    assert depth_errors(with_nan, pred)["abs_rel"] < 1e-9


def test_rgbd_folder_reads_slambook2(shared_data):
    src = RgbdFolder(shared_data / "slambook2_rgbd5")
    assert len(src) == 5 and src[0].image.shape == (480, 640, 3)
    d = src.depth(0)
    assert d.dtype == np.float32 and 0.3 < np.median(d[d > 0]) < 10
    assert src.gt_poses.shape == (5, 4, 4) and src.K[0, 0] == 518.0


@pytest.mark.timeout(200)
def test_eval_depth_cli_prints_metrics(tiny_synth, shared_data, tmp_path, venv_bin):
    torch.manual_seed(0)
    path = tmp_path / "p.pt"
    new_checkpoint(PriorsMeta(height=64, width=192)).save(path)
    proc = subprocess.run([str(venv_bin / "sginit"), "eval-depth", "--priors", str(path), "--input", str(tiny_synth),
                           str(shared_data / "slambook2_rgbd5"), "--stride", "3"], capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert set(out["mean"]) >= {"abs_rel", "sq_rel", "rmse", "delta1"}
    assert out[str(tiny_synth)]["frames"] == 4 and out["mean"]["abs_rel"] > 0
    # poses without depth (kitti_seq_a): the pose section alone
    kitti = subprocess.run([str(venv_bin / "sginit"), "eval-depth", "--priors", str(path), "--input",
                            str(shared_data / "kitti_seq_a"), "--stride", "10"], capture_output=True, text=True,
                           timeout=180)
    assert kitti.returncode == 0, kitti.stderr
    pose = json.loads(kitti.stdout)["pose"]
    assert pose["pairs"] == 5 and pose["rot_gt_deg"] > 0 and "abs_rel" not in json.loads(kitti.stdout)
    bad = subprocess.run([str(venv_bin / "sginit"), "eval-depth", "--priors", str(tmp_path / "nope.pt"), "--input",
                          str(tiny_synth)], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "does not exist" in bad.stderr


def test_depth_png_draws_the_priors_view_of_a_recording_without_ground_truth(tmp_path, capsys):
    """A folder of plain frames (no depth, no poses), 4:3 like malaga07, cropped as in training."""
    import cv2
    from matplotlib.image import imread

    from sginit_ros.cli import main
    from sginit_ros.data.synthetic import SyntheticSource

    folder = tmp_path / "frames"
    (folder / "images").mkdir(parents=True)
    for frame in SyntheticSource("urban", frames=3, seed=1, size=(240, 320)):
        cv2.imwrite(str(folder / "images" / f"{frame.index:04d}.png"), frame.image[..., ::-1])
    np.savetxt(folder / "K.txt", np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]]))
    out = tmp_path / "depth.png"
    args = ["depth-png", "--input", str(folder), "--frames", "0", "2", "7", "--crop", "0.6", "--out", str(out)]
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == [0, 2]  # 7 is past the end
    assert imread(out).shape[0] > imread(out).shape[1] / 4  # two rows of panels
    assert main(args) == 2 and "exists" in capsys.readouterr().err  # never overwritten
