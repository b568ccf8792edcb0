"""A new keyframe's depth started from the map: the last keyframe's depth moved into the new view,
DepthNet mapped onto it by a scale and a shift where none lands."""
from types import SimpleNamespace

import numpy as np
import torch

from sginit_ros.frontend.map_depth_start import affine_scaled, map_depth_start, splat_inverse_depth

K_BA = (40.0, 40.0, 39.5, 11.5)  # a 24 x 80 BA grid
H, W = 24, 80


def _moved(tx=0.0, tz=0.0, yaw=0.0):
    """T_new_last of a camera that moved by (tx, 0, tz) in the last camera's frame and turned by yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])  # new camera's axes in the last camera's frame
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ np.array([tx, 0.0, tz])
    return T


def test_a_wall_ahead_lands_nearer_by_the_step():
    disp = np.full((H, W), 1 / 10.0)  # a wall 10 m ahead
    splat = splat_inverse_depth(disp, _moved(tz=2.0), K_BA)
    hit = splat > 0  # (the view grows by 10 / 8: about 1 - 0.8^2 of the pixels get no point)
    assert 0.6 < hit.mean() < 0.7 and np.allclose(splat[hit], 1 / 8.0)


def test_a_sideways_step_leaves_the_side_it_uncovers_empty():
    disp = np.full((H, W), 1 / 5.0)
    splat = splat_inverse_depth(disp, _moved(tx=1.0), K_BA)  # moved right: the right edge is new
    hit = splat > 0
    assert not hit[:, -6:].any() and hit[:, :W - 10].all()


def test_the_nearest_point_wins_where_two_land():
    disp = np.full((H, W), 1 / 10.0)
    disp[:, :W // 2] = 1 / 4.0  # a near box on the left half, a far wall on the right
    splat = splat_inverse_depth(disp, _moved(tx=-1.0), K_BA)  # moving left: the box slides 10 px, the wall 4
    # the box's column 35 and the wall's 41 land at 45: the box wins though the wall's point comes later
    assert np.isclose(splat[H // 2, 45], 1 / 4.0)


def test_holes_get_depthnets_shape_by_the_scale_and_shift_that_fit_the_splat():
    rng = np.random.default_rng(0)
    prior = rng.uniform(0.1, 1.0, (H, W))
    splat = np.where(np.arange(W)[None] < 50, 2.5 * prior + 0.1, 0.0)  # columns 50 on: a hole
    assert np.allclose(affine_scaled(prior, splat), 2.5 * prior + 0.1)
    # a negative shift: where it would take the inverse depth to 0 or below, the median ratio instead
    splat = np.where((np.arange(W)[None] < 50) & (prior > 0.5), 2.0 * prior - 0.3, 0.0)
    filled = affine_scaled(prior, splat)
    low = 2.0 * prior - 0.3 <= 1e-6
    ratio = np.median(splat[splat > 0] / prior[splat > 0])
    assert low.any() and np.allclose(filled[low], prior[low] * ratio)
    assert np.allclose(filled[~low], 2.0 * prior[~low] - 0.3)
    # a prior flat where the splat lands cannot tell a shift from a scale: one ratio, also in the hole
    flat = np.where(splat > 0, 0.2, 0.4)
    assert np.allclose(affine_scaled(flat, np.where(splat > 0, 0.5, 0.0)), flat * 2.5)
    assert affine_scaled(prior, np.where(splat > 0, 2.0 - prior, 0.0)) is None  # not increasing
    few = np.zeros((H, W))
    few[0, :10] = 1.0
    assert affine_scaled(prior, few) is None and affine_scaled(prior, np.zeros((H, W))) is None


def test_the_start_keeps_the_map_where_it_lands_and_none_where_nothing_does():
    rows = 0.1 + 0.01 * np.arange(H)[:, None] * np.ones((1, W))  # nearer towards the bottom, like a road
    last = SimpleNamespace(G=torch.eye(4, dtype=torch.float64), disp=torch.from_numpy(rows))
    prior = torch.from_numpy((rows - 0.02) / 2.0)  # DepthNet's: half the scale and a shift
    G_new = torch.from_numpy(_moved(tx=1.0))  # (world = the last camera; a sideways step keeps each row's depth)
    start = map_depth_start(last, G_new, prior, K_BA).numpy()
    splat = splat_inverse_depth(last.disp.numpy(), G_new.numpy(), K_BA)
    assert np.array_equal(start[splat > 0], splat[splat > 0])
    assert np.allclose(start[:, -5:], rows[:, -5:])  # the hole: DepthNet x 2 + 0.02, the map's depth
    behind = torch.from_numpy(_moved(yaw=np.pi))
    assert map_depth_start(last, behind, prior, K_BA) is None
