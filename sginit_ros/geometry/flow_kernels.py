"""The per-pixel half of the update operator's reduction of a flow pair to the BA grid
(geometry/flow.py: flow_pair_on_grid), compiled with numba: the confidence's exponent from the
forward-backward and grey-level errors, and the confidence-weighted mean flow of each s x s
block, each one pass over the pixels instead of a dozen image-sized numpy temporaries (a
fifth of an update-operator look went there). The image lookups stay cv2.remap's.

The numbers are the numpy / OpenCV path's to the last bit (test/geometry/test_flow_kernels.py):
the same float32 operations in the same order, and cv2.resize INTER_AREA's block mean at an
integer factor (a block's values summed row by row, four at a time, then scaled by 1/area).
The kernels release the GIL: the operator's threads run them at once."""
from __future__ import annotations

import numpy as np
from numba import njit

CACHE = True  # numba's on-disk cache: compiled once per install (with the BA kernels)
_ONE = np.float32(1.0)


@njit(cache=CACHE, nogil=True)
def confidence_exponent(img_a, grey_b, f_ab, back, fb_var, photo_sigma, out):
    """out = -(|f_ab + back|^2 / fb_var + (|I_a - grey_b| / photo_sigma)^2) where flow a->b lands
    inside image b, -inf elsewhere (exp gives the confidence, 0 outside); grey_b and back: image b
    and the backward flow where flow a->b lands (cv2.remap)."""
    H, W = img_a.shape
    for y in range(H):
        for x in range(W):
            u = np.float32(x) + f_ab[y, x, 0]
            v = np.float32(y) + f_ab[y, x, 1]
            if not (u >= 0 and u <= W - 1 and v >= 0 and v <= H - 1):
                out[y, x] = -np.inf
                continue
            e0, e1 = f_ab[y, x, 0] + back[y, x, 0], f_ab[y, x, 1] + back[y, x, 1]
            q = np.float32(abs(np.int32(grey_b[y, x]) - np.int32(img_a[y, x]))) / photo_sigma
            out[y, x] = -((e0 * e0 + e1 * e1) / fb_var + q * q)


@njit(cache=CACHE)
def _block_sum(values):
    """OpenCV's INTER_AREA sum of one block (row-major values): four at a time, then the rest."""
    acc = np.float32(0.0)
    n, k = values.shape[0], 0
    while k <= n - 4:
        acc += values[k] + values[k + 1] + values[k + 2] + values[k + 3]
        k += 4
    while k < n:
        acc += values[k]
        k += 1
    return acc


@njit(cache=CACHE, nogil=True)
def pool_confidence(xy, conf, s):
    """geometry/flow.py's pool_to_grid(xy, conf, s) for an image whose sides s divides: BA-grid
    targets (block centre + the confidence-weighted mean flow, or the plain mean where no
    confidence) and per-channel weights (the block's mean confidence)."""
    H, W = conf.shape
    hb, wb = H // s, W // s
    target = np.empty((hb, wb, 2), np.float32)
    weight = np.empty((hb, wb, 2), np.float32)
    scale = _ONE / np.float32(s * s)
    fs = np.float32(s)
    c_, n0, n1 = np.empty(s * s, np.float32), np.empty(s * s, np.float32), np.empty(s * s, np.float32)
    m0, m1 = np.empty(s * s, np.float32), np.empty(s * s, np.float32)
    for by in range(hb):
        for bx in range(wb):
            k = 0
            for dy in range(s):
                y = by * s + dy
                for dx in range(s):
                    x = bx * s + dx
                    g0 = (xy[y, x, 0] - np.float32(x)) / fs
                    g1 = (xy[y, x, 1] - np.float32(y)) / fs
                    c = conf[y, x]
                    c_[k], n0[k], n1[k], m0[k], m1[k] = c, g0 * c, g1 * c, g0, g1
                    k += 1
            wsum = _block_sum(c_) * scale
            if wsum > np.float32(1e-6):
                d = max(wsum, np.float32(1e-6))
                flow0, flow1 = (_block_sum(n0) * scale) / d, (_block_sum(n1) * scale) / d
            else:
                flow0, flow1 = _block_sum(m0) * scale, _block_sum(m1) * scale
            target[by, bx, 0] = np.float32(bx) + flow0
            target[by, bx, 1] = np.float32(by) + flow1
            weight[by, bx, 0] = weight[by, bx, 1] = wsum
    return target, weight


def compile_all() -> float:
    """Compile (or load from numba's cache) the kernels on a tiny image; returns the seconds."""
    import time

    t0 = time.perf_counter()
    img, flow, out = np.zeros((8, 8), np.uint8), np.zeros((8, 8, 2), np.float32), np.empty((8, 8), np.float32)
    confidence_exponent(img, img, flow, flow, np.float32(0.25), np.float32(12.0), out)
    pool_confidence(flow, np.exp(out), 4)  # (flow as the landing points: any float32 map)
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"sginit_ros flow kernels compiled (or loaded from numba's cache) in {compile_all():.1f} s")
