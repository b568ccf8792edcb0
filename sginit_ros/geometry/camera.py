"""Pinhole intrinsics and the one place where a resize rescales them."""
from __future__ import annotations

import numpy as np


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def kitti_like_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI's normalised intrinsics (fx = 0.58 W, fy = 1.92 H, centred), as Monodepth2 uses."""
    return intrinsics_matrix(0.58 * width, 1.92 * height, 0.5 * width, 0.5 * height)


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K for an image resized from src_hw to dst_hw (both (height, width)).

    Pixel centres sit at integer coordinates, so the principal point maps as
    c' = (c + 0.5) * s - 0.5, the same convention cv2.resize samples with.
    """
    sy = dst_hw[0] / src_hw[0]
    sx = dst_hw[1] / src_hw[1]
    out = np.asarray(K, dtype=np.float64).copy()
    out[0, 0] *= sx
    out[0, 1] *= sx
    out[1, 1] *= sy
    out[0, 2] = (out[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (out[1, 2] + 0.5) * sy - 0.5
    return out


def parse_size(text: str) -> tuple[int, int]:
    """'192x640' -> (192, 640): height x width, as the CLI flags are written."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise ValueError(f"size must look like HEIGHTxWIDTH (e.g. 192x640), got {text!r}") from exc
    if h <= 0 or w <= 0:
        raise ValueError(f"size must be positive, got {text!r}")
    return h, w
