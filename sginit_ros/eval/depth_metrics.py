"""`sginit eval-depth`: the paper's depth metrics (Abs.Rel, Sq.Rel, RMSE,
δ<1.25) with per-image median scaling and an 80 m cap."""
from __future__ import annotations

import numpy as np

from sginit_ros.data.frame import DataError

MIN_EVAL_DEPTH = 1e-3
MAX_EVAL_DEPTH = 80.0


def depth_errors(gt: np.ndarray, pred: np.ndarray, median_scaling: bool = True) -> dict | None:
    """Metrics on pixels with ground truth, or None when an image has none."""
    valid = np.isfinite(gt) & (gt > MIN_EVAL_DEPTH) & (gt < MAX_EVAL_DEPTH) & np.isfinite(pred) & (pred > 0)
    if valid.sum() < 10:
        return None
    g, p = gt[valid].astype(np.float64), pred[valid].astype(np.float64)
    scale = float(np.median(g) / np.median(p)) if median_scaling else 1.0
    p = np.clip(p * scale, MIN_EVAL_DEPTH, MAX_EVAL_DEPTH)
    ratio = np.maximum(g / p, p / g)
    return {"abs_rel": float(np.mean(np.abs(g - p) / g)), "sq_rel": float(np.mean((g - p) ** 2 / g)),
            "rmse": float(np.sqrt(np.mean((g - p) ** 2))), "delta1": float(np.mean(ratio < 1.25)),
            "scale": scale}


def evaluate_depth(priors, source, stride: int = 1, progress=None) -> dict:
    if not getattr(source, "has_depth", False):
        raise DataError("the input has no ground-truth depth to evaluate against")
    rows = []
    for i in range(0, len(source), stride):
        gt = source.depth(i)
        if gt is None:
            continue
        frame = source[i]
        inv = priors.inv_depth(frame.image, size=gt.shape)[0, 0].cpu().numpy()
        m = depth_errors(gt, 1.0 / inv)
        if m:
            rows.append(m)
        if progress:
            progress(i)
    if not rows:
        raise DataError("no frame had valid ground-truth depth")
    keys = ("abs_rel", "sq_rel", "rmse", "delta1")
    out = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    out["frames"] = len(rows)
    scales = np.array([r["scale"] for r in rows])
    out["median_scale"] = float(np.median(scales))
    out["scale_std_over_median"] = float(np.std(scales) / np.median(scales))  # scale consistency across frames
    return out
