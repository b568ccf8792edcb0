"""The camera's height above the road from a depth map, and `sginit run --camera-height`."""
import json

import cv2
import numpy as np
import pytest

from sginit_ros.data.synth.trajectory import CAMERA_HEIGHT
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.frontend.metric_scale import camera_height, metric_scale, road_points
from sginit_ros.geometry.camera import scale_intrinsics


@pytest.fixture(scope="module")
def drive():
    return SyntheticSource("urban", frames=6, seed=4, size=(96, 320))


def _ba_grid(src, i, scale=1.0):
    """The BA grid's inverse depth (in map units `scale` times larger than metres) and its K."""
    depth = src.depth(i)
    inv = np.divide(1.0, depth, out=np.zeros_like(depth), where=depth > 0) / scale
    K = scale_intrinsics(src[i].K, (96, 320), (12, 40))
    return cv2.resize(inv.astype(np.float32), (40, 12), interpolation=cv2.INTER_AREA), \
        np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def test_the_road_under_the_horizon_gives_the_cameras_height(drive):
    rng = np.random.default_rng(0)
    heights = [camera_height(road_points(*_ba_grid(drive, i)), rng) for i in range(len(drive))]
    assert all(h == pytest.approx(CAMERA_HEIGHT, rel=0.05) for h in heights), heights  # (the render bounces a bit)
    # in a map 7x larger (map units of a seventh of a metre) the scale is found
    maps = [_ba_grid(drive, i, scale=7.0) for i in range(len(drive))]
    scale, used = metric_scale([m for m, _ in maps], maps[0][1], CAMERA_HEIGHT)
    assert used == len(drive) and scale == pytest.approx(1 / 7.0, rel=0.05)
    assert camera_height(np.zeros((5, 3)), rng) is None  # too few points: no plane


def test_to_metres_scales_positions_and_depths_by_the_scale_found(drive):
    from types import SimpleNamespace

    import torch

    from sginit_ros.frontend.types import Trajectory
    from sginit_ros.pipeline import to_metres

    maps = {i: _ba_grid(drive, i, scale=7.0)[0] for i in range(len(drive))}
    K = _ba_grid(drive, 0)[1]
    traj = Trajectory(np.arange(3), np.tile(np.eye(4), (3, 1, 1)), np.ones(3, bool), np.arange(3))
    traj.T_world_cam[:, :3, 3] = np.arange(9.0).reshape(3, 3)
    before = {k: v.copy() for k, v in maps.items()}
    out = to_metres(SimpleNamespace(K_ba=torch.from_numpy(K)), traj, maps, CAMERA_HEIGHT, skip=2)
    s = out["metres_per_map_unit"]
    assert s == pytest.approx(1 / 7.0, rel=0.05) and out["keyframes"] == len(drive) - 2
    assert np.allclose(traj.T_world_cam[:, :3, 3], s * np.arange(9.0).reshape(3, 3))
    assert all(np.allclose(maps[k], before[k] / s) for k in maps)


@pytest.mark.slow
def test_run_with_the_camera_height_writes_metres(tmp_path, capsys):
    from sginit_ros.cli import main
    from sginit_ros.data.kitti_writer import write_synthetic_kitti

    root = tmp_path / "drive"
    write_synthetic_kitti(root, dict(preset="urban", frames=36, seed=4, size=(192, 640)), workers=2)
    assert main(["run", "--input", str(root), "--no-global-ba", "--out", str(tmp_path / "metres"),
                 "--camera-height", str(CAMERA_HEIGHT)]) == 0
    metric = json.loads(capsys.readouterr().out)
    assert metric["metric_scale"]["keyframes"] > 0 and metric["metric_scale"]["metres_per_map_unit"] > 0
    # in metres: the Sim(3) alignment to the metric ground truth needs (about) no scale
    assert abs(metric["metrics"]["sim3_scale"] - 1) < 0.15, metric
