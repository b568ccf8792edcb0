"""Photometric consistency of a sequence's ground truth: warping frame j into
frame i with i's depth and the relative pose must reproduce frame i."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sginit_ros.geometry.warp import inverse_warp


def perturbation(rot_deg: float = 0.0, trans_m: float = 0.0, axis=(0.0, 1.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rot_deg) * np.asarray(axis, float)).as_matrix()
    T[:3, 3] = trans_m * np.asarray(axis, float)
    return T


def warp_error(img_i, depth_i, img_j, depth_j, K, T_world_i, T_world_j, moving_i=None,
               T_error: np.ndarray | None = None, erode: int = 2) -> dict:
    """Mean absolute grey-level error of frame j warped into frame i, over static,
    unoccluded pixels with depth. T_error (optional) perturbs the relative pose."""
    import cv2

    T_j_i = np.linalg.inv(T_world_j) @ T_world_i
    if T_error is not None:
        T_j_i = T_error @ T_j_i
    warped, valid = inverse_warp(img_j, depth_i, K, T_j_i, src_depth=depth_j)
    if moving_i is not None:
        valid &= ~moving_i
    # Depth edges mix foreground and background colours: keep away from them.
    edges = cv2.Canny((np.log1p(depth_i) * 40).astype(np.uint8), 8, 16) > 0
    edges |= depth_i <= 0
    if erode:
        edges = cv2.dilate(edges.astype(np.uint8), np.ones((2 * erode + 1,) * 2, np.uint8)) > 0
    valid &= ~edges
    diff = np.abs(warped.astype(np.float32) - img_i.astype(np.float32))
    if diff.ndim == 3:
        diff = diff.mean(-1)
    return {"mean_abs_error": float(diff[valid].mean()) if valid.any() else float("nan"),
            "median_abs_error": float(np.median(diff[valid])) if valid.any() else float("nan"),
            "valid_fraction": float(valid.mean())}
