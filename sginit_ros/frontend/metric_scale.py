"""Metric scale from a known camera height: a car's camera sits a known height above the road
(KITTI's about 1.65 m). Each keyframe's depth gives the road plane in the rows under the horizon;
the camera's distance to it in map units, against the true height, is the map's scale. The
median over keyframes is kept, so trajectories and depth come out in metres.

The plane is found by RANSAC among the lower BA-grid rows' points, with its normal near the
camera's down axis (optical frame: y down) so that walls and cars are not taken for the road.

The map's near road is too far (it leaves the image by the next keyframe and is measured only
through a large backward flow, which DIS reads short), so the depth plane alone overstates the
height by 5-20%. Where a keyframe still holds its image, the plane's height, pitch and roll are refined
photometrically: the road ahead of the camera, warped into the previous keyframe (where it is
further away and still in view) through the plane's homography, must match that image."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

LOWER_SHARE = 0.4  # the image's lower rows searched for the road
MAX_TILT_DEG = 15.0  # the road's normal within this of the camera's down axis (a car's camera looks level)
INLIER_SHARE = 0.03  # a point on the plane is within this share of the camera height of it
MIN_INLIERS = 30
ITERATIONS = 200
# photometric refinement: the lane ahead (the lower rows' middle half of the columns), textured pixels
CENTRE_SHARE = 0.5
MIN_GRADIENT = 20.0  # Sobel magnitude (grey levels): flat asphalt says nothing about the plane
MIN_PIXELS = 200
MAX_PIXELS = 8000  # textured pixels used at most (an even subsample): the cost per keyframe stays bounded
HEIGHT_FACTORS = np.geomspace(0.6, 1.6, 35)  # around the depth plane's height
PITCH_OFFSETS_DEG = np.arange(-4.0, 4.01, 1.0)  # the depth plane's tilt is off by a few degrees too
ROLL_OFFSETS_DEG = (-2.0, 0.0, 2.0)  # and its roll (a cambered road, the camera's mount)
MIN_REFINED = 10  # fewer refined keyframes than this: the depth planes' median is kept
MAX_REFINED = 60  # keyframe pairs refined at most (evenly spread): a long run's cost stays bounded


@dataclass
class RoadView:
    """One keyframe as the scale sees it: BA-grid inverse depth (map units), and where it still has
    them its grey working-resolution image and world->camera pose."""
    inv_depth: np.ndarray
    image: np.ndarray | None = None
    G: np.ndarray | None = None
    session: int = 0  # (poses of different map sessions are not comparable)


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


def road_plane(points: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float] | None:
    """(unit normal pointing down, the camera's distance to the plane) in the points' units, or None."""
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
    return normal, float(abs(normal @ centre))


def camera_height(points: np.ndarray, rng: np.random.Generator) -> float | None:
    """The camera's distance to the road plane in the points' units, or None without a plane."""
    plane = road_plane(points, rng)
    return None if plane is None else plane[1]


def _tilted(normal: np.ndarray, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The normal turned about the camera's x axis (pitch), then its optical axis (roll)."""
    c, s = np.cos(np.radians(pitch_deg)), np.sin(np.radians(pitch_deg))
    pitched = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ normal
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ pitched


def refined_height(image: np.ndarray, G: np.ndarray, earlier_image: np.ndarray, earlier_G: np.ndarray,
                   K: np.ndarray, normal: np.ndarray, height: float) -> float | None:
    """The plane's height (map units) whose homography best maps the lane ahead in `image` onto
    `earlier_image` (median grey-level error over textured pixels), searched over HEIGHT_FACTORS,
    PITCH_OFFSETS_DEG and ROLL_OFFSETS_DEG around the depth plane (normal, height); None where too
    few pixels land."""
    h, w = image.shape[:2]
    grey = image.astype(np.float32)
    r0, c0, c1 = int(h * (1 - LOWER_SHARE)), int(w * (0.5 - CENTRE_SHARE / 2)), int(w * (0.5 + CENTRE_SHARE / 2))
    v, u = np.mgrid[r0:h, c0:c1]
    gradient = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))[r0:h, c0:c1]
    textured = gradient > MIN_GRADIENT
    if textured.sum() < MIN_PIXELS:
        return None
    keep = slice(None, None, -(-int(textured.sum()) // MAX_PIXELS))
    us, vs = u[textured][keep], v[textured][keep]
    rays = np.stack([us, vs, np.ones(len(us))], -1) @ np.linalg.inv(K).T
    reference = grey[r0:h, c0:c1][textured][keep]
    T = earlier_G @ np.linalg.inv(G)  # this camera -> the earlier one
    KR, Kt = K @ T[:3, :3], K @ T[:3, 3]
    target = earlier_image.astype(np.float32)

    best_error, best_height = np.inf, None
    tilts = [(pitch, roll) for roll in ROLL_OFFSETS_DEG for pitch in PITCH_OFFSETS_DEG]
    for pitch, roll in tilts:  # (every factor at once: the projection is affine in the height)
        along = rays @ _tilted(normal, pitch, roll)
        ahead = along > 1e-3
        A = (rays * (height / np.where(ahead, along, 1.0))[:, None]) @ KR.T
        f = HEIGHT_FACTORS[:, None]  # (factors, pixels) below
        z = f * A[:, 2] + Kt[2]
        x, y = (f * A[:, 0] + Kt[0]) / np.maximum(z, 1e-9), (f * A[:, 1] + Kt[1]) / np.maximum(z, 1e-9)
        inside = ahead & (z > 1e-9) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
        warped = cv2.remap(target, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR)
        errors = np.abs(warped - reference)
        for n in np.flatnonzero(inside.sum(1) >= MIN_PIXELS):
            e = float(np.median(errors[n][inside[n]]))
            if e < best_error:
                best_error, best_height = e, float(HEIGHT_FACTORS[n] * height)
    return best_height


def metric_scale(views, K_ba, height_m: float, K: np.ndarray | None = None, seed: int = 0) -> dict:
    """Metres per map unit from keyframes in order (RoadView, or bare BA-grid inverse depths):
    the median over keyframes of the true height over the camera's height above the road, refined
    photometrically against the previous keyframe where both hold image and pose (and K, the
    working resolution's intrinsics, is given) and enough of them do. Returns the scale (None
    without any road plane), the keyframes that gave a plane and those refined."""
    rng = np.random.default_rng(seed)
    views = [v if isinstance(v, RoadView) else RoadView(np.asarray(v)) for v in views]
    planes = [road_plane(road_points(np.asarray(v.inv_depth, dtype=np.float64), K_ba), rng) for v in views]
    depth_ratios = [height_m / p[1] for p in planes if p is not None and p[1] > 0]
    pairs = [n for n in range(1, len(views)) if planes[n] is not None and K is not None and
             views[n].session == views[n - 1].session and
             all(x.image is not None and x.G is not None for x in views[n - 1:n + 1])]
    if len(pairs) > MAX_REFINED:
        pairs = [pairs[int(i)] for i in np.linspace(0, len(pairs) - 1, MAX_REFINED).round()]
    refined = []
    if len(pairs) >= MIN_REFINED:
        for n in pairs:
            height = refined_height(views[n].image, np.asarray(views[n].G, np.float64), views[n - 1].image,
                                    np.asarray(views[n - 1].G, np.float64), np.asarray(K, np.float64), *planes[n])
            if height is not None and height > 0:
                refined.append(height_m / height)
    ratios = refined if len(refined) >= MIN_REFINED else depth_ratios
    return {"metres_per_map_unit": float(np.median(ratios)) if ratios else None,
            "keyframes": len(depth_ratios), "refined_keyframes": len(refined) if ratios is refined else 0}
