"""A new keyframe's inverse depth started from the map (frontend.map_depth_start): the last
keyframe's refined inverse depth splatted into the new view where it lands, and DepthNet's
where nothing lands, mapped onto the splat by a fitted scale and shift. On a forward drive the
pixels nothing lands on are the near road at the bottom, where DepthNet's shape errs most; a start from
DepthNet everywhere carries that error into the map's scale (docs/RESULTS.md, the urban drift)."""
from __future__ import annotations

import numpy as np
import torch

from sginit_ros.geometry.camera import intrinsics_matrix
from sginit_ros.geometry.warp import backproject, project

MIN_FIT_HITS = 50  # splatted pixels the scale-and-shift fit needs


def splat_inverse_depth(disp: np.ndarray, T_new_last: np.ndarray, K_ba) -> np.ndarray:
    """Inverse depth (h, w) of keyframe `last` moved into the new view by T_new_last (4x4, last's
    camera -> new camera), at the pixel each lands on (the nearest where several land); 0 where none."""
    h, w = disp.shape
    K = intrinsics_matrix(*(float(k) for k in K_ba))
    ok = np.isfinite(disp) & (disp > 1e-6)
    points = backproject(1.0 / np.where(ok, disp, 1.0), K)[ok]
    u, v, z = project(points @ T_new_last[:3, :3].T + T_new_last[:3, 3], K)
    front = z > 1e-3
    un, vn, z = np.round(u[front]).astype(np.int64), np.round(v[front]).astype(np.int64), z[front]
    inside = (un >= 0) & (un < w) & (vn >= 0) & (vn < h)
    out = np.zeros((h, w))
    np.maximum.at(out, (vn[inside], un[inside]), 1.0 / z[inside])
    return out


def affine_scaled(prior: np.ndarray, splat: np.ndarray) -> np.ndarray | None:
    """`prior` mapped onto `splat` by the scale and shift that fit it best over the pixels the splat
    covers (least squares of the relative residual); the median ratio alone where the prior is flat;
    None where too few are covered or the fit is not increasing. DepthNet's shape error is
    mostly a compressed range (far too near, the near road too far: docs/RESULTS.md, Priors), which
    a shift of its inverse depth undoes; where the fit falls to 0 or below (far pixels under a
    negative shift) the median ratio scales it instead."""
    hit = splat > 0
    if hit.sum() < MIN_FIT_HITS:
        return None
    p, q = prior[hit], splat[hit]
    ratio = np.median(q / np.maximum(p, 1e-9))
    if np.std(p) < 1e-3 * np.mean(p):  # (a flat prior cannot tell a shift from a scale)
        return prior * ratio
    w = 1.0 / np.maximum(q, 1e-9)
    a, b = np.linalg.lstsq(np.stack([p, np.ones_like(p)], 1) * w[:, None], q * w, rcond=None)[0]
    if a <= 0:  # (DepthNet's shape does not follow the map's here: the caller keeps its start)
        return None
    out = a * prior + b
    return np.where(out > 1e-6, out, prior * ratio)


def map_depth_start(last, G_new: torch.Tensor, prior_disp: torch.Tensor, K_ba) -> torch.Tensor | None:
    """The new keyframe's initial inverse depth in the map's scale from keyframe `last` (its .G and
    .disp) and DepthNet's `prior_disp` (priors' scale), the new pose G_new (world->camera); None where
    too little of `last` lands in the new view or DepthNet does not follow it (affine_scaled's None:
    the caller keeps its start)."""
    if last.disp is None:
        return None
    T_new_last = (G_new @ torch.linalg.inv(last.G)).double().numpy()
    splat = splat_inverse_depth(last.disp.double().numpy(), T_new_last, np.asarray(K_ba, dtype=np.float64))
    start = affine_scaled(prior_disp.double().numpy(), splat)
    if start is None:
        return None
    start = np.where(splat > 0, splat, start)
    return torch.from_numpy(start).to(prior_disp.dtype)


def keyframe_depth_start(enabled: bool, initialized: bool, history: list, G_new: torch.Tensor,
                         prior_disp: torch.Tensor | None, disp: torch.Tensor, K_ba) -> torch.Tensor:
    """A new keyframe's initial inverse depth: `disp` (the initializer's), or where `enabled`
    (frontend.map_depth_start), the map is initialised and DepthNet gave prior_disp, the start
    from the last of `history` (the keyframes before it)."""
    if not (enabled and initialized and history and prior_disp is not None):
        return disp
    start = map_depth_start(history[-1], G_new, prior_disp, K_ba)
    return disp if start is None else start
