"""Inverse warping with depth and a relative pose (numpy + OpenCV)."""
from __future__ import annotations

import cv2
import numpy as np


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """HxW z-depth -> HxWx3 points in the camera frame."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth.astype(np.float64)], -1)


def project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (...x3) -> pixel u, v and z."""
    z = points[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * points[..., 0] / z + K[0, 2]
        v = K[1, 1] * points[..., 1] / z + K[1, 2]
    return u, v, z


def inverse_warp(src_image: np.ndarray, tgt_depth: np.ndarray, K: np.ndarray, T_src_tgt: np.ndarray,
                 src_depth: np.ndarray | None = None, occlusion_tol: float = 0.05):
    """Sample the source image at the projections of the target pixels.

    Returns (warped, valid): valid marks target pixels with depth that land inside
    the source image and, when src_depth is given, are not occluded there.
    """
    pts = backproject(tgt_depth, K) @ T_src_tgt[:3, :3].T + T_src_tgt[:3, 3]
    u, v, z = project(pts, K)
    h, w = tgt_depth.shape
    valid = (tgt_depth > 0) & (z > 1e-3) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    map_u = np.where(valid, u, -1).astype(np.float32)
    map_v = np.where(valid, v, -1).astype(np.float32)
    warped = cv2.remap(src_image, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if src_depth is not None:
        d_src = cv2.remap(src_depth.astype(np.float32), map_u, map_v, cv2.INTER_NEAREST)
        valid &= np.abs(d_src - z) < occlusion_tol * np.maximum(z, 1e-3)
    return warped, valid
