"""Metric scale from a known camera height: a car's camera sits a known height above the road
(KITTI's about 1.65 m). Each keyframe's depth gives the road plane in the rows under the horizon;
the camera's distance to it in map units, against the true height, is the map's scale. The
median over keyframes is kept, so trajectories and depth come out in metres.

The plane is found by RANSAC among the lower BA-grid rows' points, with its normal near the
camera's down axis (optical frame: y down) so that walls and cars are not taken for the road."""
from __future__ import annotations

import numpy as np

LOWER_SHARE = 0.4  # the image's lower rows searched for the road
MAX_TILT_DEG = 30.0  # the road's normal within this of the camera's down axis
INLIER_SHARE = 0.03  # a point on the plane is within this share of the camera height of it
MIN_INLIERS = 30
ITERATIONS = 200


def road_points(inv_depth: np.ndarray, K_ba) -> np.ndarray:
    """(n, 3) camera-frame points of the lower rows of a BA-grid inverse depth map (map units)."""
    h, w = inv_depth.shape
    fx, fy, cx, cy = (float(v) for v in K_ba)
    rows = slice(int(round(h * (1 - LOWER_SHARE))), h)
    v, u = np.mgrid[rows, 0:w]
    d = inv_depth[rows]
    ok = np.isfinite(d) & (d > 1e-6)
    z = 1.0 / d[ok]
    return np.stack([(u[ok] - cx) / fx * z, (v[ok] - cy) / fy * z, z], -1)


def camera_height(points: np.ndarray, rng: np.random.Generator) -> float | None:
    """The camera's distance to the road plane in the points' units, or None without a plane."""
    if len(points) < MIN_INLIERS:
        return None
    best, best_count = None, 0
    cos_max = np.cos(np.radians(MAX_TILT_DEG))
    for _ in range(ITERATIONS):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n /= norm
        if n[1] < 0:
            n = -n  # (pointing down, as the camera's y)
        if n[1] < cos_max:
            continue
        offset = float(n @ a)  # the camera's distance to the plane n.p = offset
        if offset <= 0:
            continue
        count = int((np.abs(points @ n - offset) < INLIER_SHARE * offset).sum())
        if count > best_count:
            best, best_count = (n, offset), count
    if best is None or best_count < MIN_INLIERS:
        return None
    n, offset = best
    inliers = points[np.abs(points @ n - offset) < INLIER_SHARE * offset]
    centre = inliers.mean(0)  # least squares over the inliers: the smallest singular vector
    normal = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
    if normal[1] < 0:
        normal = -normal
    return float(abs(normal @ centre))


def metric_scale(keyframe_depths, K_ba, height_m: float, seed: int = 0) -> tuple[float | None, int]:
    """(metres per map unit, keyframes that gave a plane): the median over keyframes of the true
    height over the camera's height above the road found in each one's depth."""
    rng = np.random.default_rng(seed)
    ratios = []
    for inv_depth in keyframe_depths:
        h = camera_height(road_points(np.asarray(inv_depth, dtype=np.float64), K_ba), rng)
        if h is not None and h > 0:
            ratios.append(height_m / h)
    return (float(np.median(ratios)) if ratios else None), len(ratios)
