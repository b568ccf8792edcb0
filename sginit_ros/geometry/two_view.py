"""Relative pose of two frames from a dense flow field: the essential matrix
(5-point, OpenCV's USAC) on a grid of flow correspondences that pass a photometric
check. A classical starting pose for a new keyframe, before bundle
adjustment: with a flat initial depth, rotation otherwise absorbs part of the
translation (the depth/rotation ambiguity) and the optimisation settles in a
wrong basin."""
from __future__ import annotations

import cv2
import numpy as np

from sginit_ros.geometry.flow import full_grid


def relative_pose_from_flow(xy: np.ndarray, photo: np.ndarray, inside: np.ndarray, K: np.ndarray,
                            stride: int = 8, photo_max: float = 10.0, min_inliers: int = 40,
                            min_parallax: float = 1.0) -> tuple[np.ndarray, int] | None:
    """T_b_a (rotation and a unit translation direction) and the inlier count, or None
    when the flow is too small or too inconsistent to decide. xy, photo, inside: the
    flow a->b's `photometric_check` (where it lands, grey-level error, inside image b)."""
    h, w = xy.shape[:2]
    src = full_grid(h, w)[stride // 2::stride, stride // 2::stride].reshape(-1, 2)
    dst = xy[stride // 2::stride, stride // 2::stride].reshape(-1, 2)
    ok = (photo[stride // 2::stride, stride // 2::stride].reshape(-1) < photo_max) & \
        inside[stride // 2::stride, stride // 2::stride].reshape(-1)
    src, dst = src[ok].astype(np.float64), dst[ok].astype(np.float64)
    if len(src) < min_inliers or np.median(np.linalg.norm(dst - src, axis=1)) < min_parallax:
        return None
    try:
        # USAC, not plain RANSAC: its local optimisation refits the model to the inliers, which
        # gives better rotations and directions on keyframe pairs, and faster.
        E, mask = cv2.findEssentialMat(src, dst, K, method=cv2.USAC_DEFAULT, prob=0.999, threshold=1.0)
        if E is None or E.shape != (3, 3):
            return None
        inliers, R, t, _ = cv2.recoverPose(E, src, dst, K, mask=mask)
    except cv2.error:  # a degenerate sample can fail OpenCV's polynomial solver (seen on fast seed 2)
        return None
    if inliers < min_inliers:
        return None
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t.ravel() / max(np.linalg.norm(t), 1e-12)
    return T, int(inliers)

