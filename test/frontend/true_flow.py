"""Ground-truth optical flow of a synthetic drive, from its rendered depth and poses."""
import numpy as np

from sginit_ros.geometry.warp import backproject, inverse_warp, project


def true_flow(depth: np.ndarray, K: np.ndarray, T_b_a: np.ndarray) -> np.ndarray:
    """(h, w, 2) where every pixel of frame a lands in frame b (full-resolution coordinates)."""
    u, v, _ = project(backproject(depth, K) @ T_b_a[:3, :3].T + T_b_a[:3, 3], K)
    return np.stack([u, v], -1).astype(np.float32)


def visible(src, a: int, b: int) -> np.ndarray:
    """Pixels of frame a that land inside frame b on the surface frame b sees (not occluded)."""
    T_b_a = np.linalg.inv(src.gt_poses[b]) @ src.gt_poses[a]
    _, valid = inverse_warp(src.depth(b), src.depth(a), src.K, T_b_a, src_depth=src.depth(b))  # (no image needed)
    return valid
