"""Ground-truth optical flow of a synthetic drive, from its rendered depth and poses."""
import cv2
import numpy as np

from sginit_ros.frontend.dis_operator import full_grid


def true_flow(depth: np.ndarray, K: np.ndarray, T_b_a: np.ndarray) -> np.ndarray:
    """(h, w, 2) where every pixel of frame a lands in frame b (full-resolution coordinates)."""
    h, w = depth.shape
    uv = full_grid(h, w).reshape(-1, 2).astype(np.float64)
    rays = np.linalg.solve(K, np.c_[uv, np.ones(len(uv))].T)
    P = T_b_a[:3, :3] @ (rays * depth.reshape(1, -1)) + T_b_a[:3, 3:]
    xy = (K @ P)[:2] / P[2]
    return xy.T.reshape(h, w, 2).astype(np.float32)


def visible(src, a: int, b: int, xy: np.ndarray) -> np.ndarray:
    """Pixels of frame a that land inside frame b on the surface frame b sees (not occluded)."""
    h, w = xy.shape[:2]
    T_b_a = np.linalg.inv(src.gt_poses[b]) @ src.gt_poses[a]
    rays = np.linalg.solve(src.K, np.c_[full_grid(h, w).reshape(-1, 2), np.ones(h * w)].T)
    Z = (T_b_a[:3, :3] @ (rays * src.depth(a).reshape(1, -1)) + T_b_a[:3, 3:])[2].reshape(h, w)
    seen = cv2.remap(src.depth(b).astype(np.float32), xy[..., 0], xy[..., 1], cv2.INTER_NEAREST)
    inside = (xy[..., 0] >= 0) & (xy[..., 0] <= w - 1) & (xy[..., 1] >= 0) & (xy[..., 1] <= h - 1)
    return inside & (np.abs(seen - Z) < 0.05 * Z)
