"""Dense optical flow on full-resolution images (numpy / OpenCV): OpenCV's DIS by preset,
sampling, composing and inverting flows, the photometric check of a flow, and its reduction
to the BA grid.
Pixel centres sit at integer coordinates, as in cv2.resize and cv2.remap."""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from sginit_ros.config import DIS_PRESETS
from sginit_ros.geometry import flow_kernels

# (the names come from the config, which validates them without importing OpenCV)
PRESETS = {name: getattr(cv2, f"DISOPTICAL_FLOW_PRESET_{name.upper()}") for name in DIS_PRESETS}


def make_dis(preset: str) -> cv2.DISOpticalFlow:
    """OpenCV's DIS optical flow with one of its presets (ultrafast, fast, medium)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown DIS preset {preset!r}: {', '.join(PRESETS)}")
    return cv2.DISOpticalFlow_create(PRESETS[preset])


@lru_cache(maxsize=4)
def full_grid(h: int, w: int) -> np.ndarray:
    """(h, w, 2) float32 pixel coordinates (u, v); cached, callers must not modify it."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return np.stack([u, v], -1)


def sample_at(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """image (or flow) bilinearly sampled at the (h, w, 2) coordinates xy, edges replicated."""
    return cv2.remap(image, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def compose_flows(f_ab: np.ndarray, f_bc: np.ndarray) -> np.ndarray:
    """Flow a->c from a->b and b->c (full resolution)."""
    return f_ab + sample_at(f_bc, full_grid(*f_ab.shape[:2]) + f_ab)


def invert_flow(f_ab: np.ndarray) -> np.ndarray:
    """Approximate flow b->a: one fixed-point step of b(y) = -f(y + b(y))."""
    return -sample_at(f_ab, full_grid(*f_ab.shape[:2]) - f_ab)


def upsample_flow(flow_ba: np.ndarray, scale: int, size: tuple[int, int]) -> np.ndarray:
    """BA-grid flow (h, w, 2) -> full-resolution flow; cv2.resize shares our pixel-centre convention."""
    return cv2.resize(np.ascontiguousarray(flow_ba * scale, dtype=np.float32), (size[1], size[0]),
                      interpolation=cv2.INTER_LINEAR)


def photometric_check(img_a: np.ndarray, img_b: np.ndarray, flow_ab: np.ndarray):
    """Where flow a->b lands (xy), |I_a - I_b(xy)| and whether xy lies inside image b."""
    h, w = img_a.shape[:2]
    xy = full_grid(h, w) + flow_ab
    mx, my = xy[..., 0], xy[..., 1]
    photo = cv2.absdiff(sample_at(img_b, xy), img_a).astype(np.float32)
    inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
    return xy, photo, inside


def _kernels_apply(size: tuple[int, int], s: int) -> bool:
    """Whether the compiled kernels give cv2.resize INTER_AREA's numbers: s divides the image (else
    OpenCV weighs partial pixels) and s > 2 (at 2 OpenCV's vector code adds in another order)."""
    return s > 2 and size[0] % s == 0 and size[1] % s == 0


def flow_pair_on_grid(img_a: np.ndarray, img_b: np.ndarray, f_ab: np.ndarray, f_ba: np.ndarray,
                      fb_sigma: float, photo_sigma: float, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Flow a->b on the BA grid (pool_to_grid), its confidence from the forward-backward error
    against flow b->a (fb_sigma, full-resolution px) and the grey-level error (photo_sigma);
    zero where it leaves image b. Compiled kernels where they give the same numbers (_kernels_apply)."""
    h, w = img_a.shape[:2]
    if (not _kernels_apply((h, w), s) or img_a.ndim != 2 or img_a.dtype != np.uint8 or img_b.dtype != np.uint8
            or f_ab.dtype != np.float32 or f_ba.dtype != np.float32):
        return _flow_pair_on_grid_numpy(img_a, img_b, f_ab, f_ba, fb_sigma, photo_sigma, s)
    xy = full_grid(h, w) + f_ab  # (one 2-channel map for both lookups)
    grey_b = cv2.remap(img_b, xy, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    back = cv2.remap(f_ba, xy, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(1e4, 1e4))
    exponent = np.empty((h, w), np.float32)
    flow_kernels.confidence_exponent(img_a, grey_b, np.ascontiguousarray(f_ab), back, np.float32(fb_sigma ** 2),
                                     np.float32(photo_sigma), exponent)
    return flow_kernels.pool_confidence(xy, np.exp(exponent, out=exponent), int(s))


def _flow_pair_on_grid_numpy(img_a, img_b, f_ab, f_ba, fb_sigma, photo_sigma, s):
    """flow_pair_on_grid in numpy and OpenCV (any size; the kernels' reference)."""
    xy, photo, inside = photometric_check(img_a, img_b, f_ab)
    back = cv2.remap(f_ba, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=(1e4, 1e4))
    fb = f_ab + back
    fb2 = fb[..., 0] * fb[..., 0] + fb[..., 1] * fb[..., 1]  # squared: no square root needed
    conf = np.exp(-(fb2 / np.float32(fb_sigma ** 2) + (photo / np.float32(photo_sigma)) ** 2))
    conf *= inside
    return _pool_to_grid_numpy(xy, conf.astype(np.float32, copy=False), s)


def pool_to_grid(xy_full: np.ndarray, conf: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution target coordinates and confidence -> BA-grid targets (in BA-grid
    pixels) and per-channel weights.

    The confidence-weighted mean *flow* of each s x s block is added to the block centre:
    averaging target coordinates instead would move the source point to the confident part
    of the block while BA projects the centre (a bias of up to (s-1)/2 px). A compiled kernel
    where it gives the same numbers (_kernels_apply)."""
    size = conf.shape
    if _kernels_apply(size, s) and xy_full.dtype == np.float32 and conf.dtype == np.float32:
        return flow_kernels.pool_confidence(np.ascontiguousarray(xy_full), np.ascontiguousarray(conf), int(s))
    return _pool_to_grid_numpy(xy_full, conf, s)


def _pool_to_grid_numpy(xy_full: np.ndarray, conf: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """pool_to_grid in numpy and OpenCV (any size; the kernel's reference)."""
    size = conf.shape
    hb, wb = size[0] // s, size[1] // s
    flow = (xy_full - full_grid(*size)) / s
    wsum = cv2.resize(conf, (wb, hb), interpolation=cv2.INTER_AREA)
    num = cv2.resize(flow * conf[..., None], (wb, hb), interpolation=cv2.INTER_AREA)
    mean_flow = cv2.resize(flow, (wb, hb), interpolation=cv2.INTER_AREA)
    flow_ba = np.where(wsum[..., None] > 1e-6, num / np.maximum(wsum, 1e-6)[..., None], mean_flow)
    target = full_grid(hb, wb) + flow_ba
    return target.astype(np.float32), np.repeat(wsum[..., None], 2, axis=-1)
