"""The camera's height above the road from a depth map, and `sginit run --camera-height`."""
import json

import cv2
import numpy as np
import pytest

from sginit_ros.data.synth.trajectory import CAMERA_HEIGHT
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.frontend.metric_scale import MIN_REFINED, RoadView, camera_height, metric_scale, road_points
from sginit_ros.geometry.camera import scale_intrinsics


@pytest.fixture(scope="module")
def drive():
    return SyntheticSource("urban", frames=6, seed=4, size=(96, 320))


def _ba_grid(src, i, scale=1.0, size=(96, 320)):
    """The BA grid's inverse depth (in map units `scale` times larger than metres) and its K."""
    depth = src.depth(i)
    inv = np.divide(1.0, depth, out=np.zeros_like(depth), where=depth > 0) / scale
    grid = (size[0] // 8, size[1] // 8)
    K = scale_intrinsics(src[i].K, size, grid)
    return cv2.resize(inv.astype(np.float32), grid[::-1], interpolation=cv2.INTER_AREA), \
        np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])


def test_the_road_under_the_horizon_gives_the_cameras_height(drive):
    rng = np.random.default_rng(0)
    heights = [camera_height(road_points(*_ba_grid(drive, i)), rng) for i in range(len(drive))]
    assert all(h == pytest.approx(CAMERA_HEIGHT, rel=0.05) for h in heights), heights  # (the render bounces a bit)
    # in a map 7x larger (map units of a seventh of a metre) the scale is found
    maps = [_ba_grid(drive, i, scale=7.0) for i in range(len(drive))]
    found = metric_scale([m for m, _ in maps], maps[0][1], CAMERA_HEIGHT)
    scale, used = found["metres_per_map_unit"], found["keyframes"]
    assert used == len(drive) and found["refined_keyframes"] == 0 and scale == pytest.approx(1 / 7.0, rel=0.05)
    assert camera_height(np.zeros((5, 3)), rng) is None  # too few points: no plane


def test_the_images_correct_a_road_placed_too_far(drive):
    """The map's flaw (the near road too far, here the whole road at 0.85 of its inverse depth, in a
    map 7x larger than metres): the depth planes alone give a scale 15% short; warping each frame's
    road into the previous image recovers the true one."""
    src = SyntheticSource("urban", frames=MIN_REFINED + 2, seed=4, size=(192, 640))
    views = []
    for i in range(len(src)):
        inv, K_ba = _ba_grid(src, i, scale=7.0, size=(192, 640))
        inv[int(round(inv.shape[0] * 0.6)):] *= 0.85
        G = np.linalg.inv(src.gt_poses[i])
        G[:3, 3] *= 7.0  # (map units of a seventh of a metre)
        views.append(RoadView(inv, cv2.cvtColor(src[i].image, cv2.COLOR_RGB2GRAY), G))
    from_depth = metric_scale([v.inv_depth for v in views], K_ba, CAMERA_HEIGHT)["metres_per_map_unit"]
    assert from_depth * 7.0 < 0.9  # the flaw is there
    found = metric_scale(views, K_ba, CAMERA_HEIGHT, K=src[0].K)
    assert found["refined_keyframes"] >= MIN_REFINED
    assert found["metres_per_map_unit"] * 7.0 == pytest.approx(1.0, abs=0.03)
    # poses of another map session are not paired: too few pairs left, the depth planes' scale
    split = [RoadView(v.inv_depth, v.image, v.G, session=n % 2) for n, v in enumerate(views)]
    assert metric_scale(split, K_ba, CAMERA_HEIGHT, K=src[0].K)["refined_keyframes"] == 0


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


def test_to_metres_says_why_it_left_the_map_units():
    from types import SimpleNamespace

    import torch

    from sginit_ros.frontend.types import Trajectory
    from sginit_ros.pipeline import to_metres

    traj = Trajectory(np.arange(2), np.tile(np.eye(4), (2, 1, 1)), np.ones(2, bool), np.arange(2))
    vo = SimpleNamespace(K_ba=torch.tensor([40.0, 40.0, 20.0, 6.0]))
    said = []
    flat = {0: np.full((12, 40), 0.1, np.float32)}  # a wall, no road
    for depths, why in (({}, "keeps no keyframe depth"), (flat, "no keyframe showed a road plane")):
        assert to_metres(vo, traj, depths, CAMERA_HEIGHT, log=said.append)["metres_per_map_unit"] is None
        assert why in said[-1]
    assert np.array_equal(traj.T_world_cam, np.tile(np.eye(4), (2, 1, 1)))


@pytest.mark.slow
def test_run_with_the_camera_height_writes_metres(tmp_path, capsys):
    from sginit_ros.cli import main
    from sginit_ros.data.kitti_writer import write_synthetic_kitti

    root = tmp_path / "drive"
    write_synthetic_kitti(root, dict(preset="urban", frames=50, seed=4, size=(192, 640)), workers=2)
    assert main(["run", "--input", str(root), "--out", str(tmp_path / "metres"),
                 "--camera-height", str(CAMERA_HEIGHT)]) == 0
    metric = json.loads(capsys.readouterr().out)
    # the final global BA's keyframes keep their images: the road planes are refined photometrically
    assert metric["metric_scale"]["refined_keyframes"] >= MIN_REFINED
    # in metres: the Sim(3) alignment to the metric ground truth needs (about) no scale
    assert abs(metric["metrics"]["sim3_scale"] - 1) < 0.05, metric


def test_the_images_correct_a_road_plane_rolled(monkeypatch):
    """A depth plane rolled by 2 degrees (the map's road tilts left-right, as on a cambered road):
    the refinement's roll search finds the height, which the pitch search alone misses."""
    import sginit_ros.frontend.metric_scale as ms

    src = SyntheticSource("urban", frames=MIN_REFINED + 2, seed=4, size=(192, 640))
    views = []
    for i in range(len(src)):
        inv, K_ba = _ba_grid(src, i, scale=7.0, size=(192, 640))
        rows = slice(int(round(inv.shape[0] * 0.6)), None)
        u = np.arange(inv.shape[1])[None, :]
        inv[rows] += np.sin(np.radians(2.0)) * (u - K_ba[2]) / K_ba[0] / (7.0 * CAMERA_HEIGHT)
        G = np.linalg.inv(src.gt_poses[i])
        G[:3, 3] *= 7.0
        views.append(RoadView(inv, cv2.cvtColor(src[i].image, cv2.COLOR_RGB2GRAY), G))
    found = metric_scale(views, K_ba, CAMERA_HEIGHT, K=src[0].K)["metres_per_map_unit"] * 7.0
    monkeypatch.setattr(ms, "ROLL_OFFSETS_DEG", (0.0,))
    pitch_only = metric_scale(views, K_ba, CAMERA_HEIGHT, K=src[0].K)["metres_per_map_unit"] * 7.0
    assert abs(found - 1.0) < 0.02 and abs(pitch_only - 1.0) > 0.04  # (0.992 and 0.918 when written)
