"""PoseNet's frame-to-frame motion against ground truth: rotation error, translation
direction error and the scale of its translation (which must match the depth's scale
for SG-Init to start the BA from consistent priors)."""
from __future__ import annotations

import numpy as np

from sginit_ros.data.frame import DataError


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a 3x3 rotation matrix, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def relative_pose_errors(T_gt: np.ndarray, T_pred: np.ndarray) -> dict | None:
    """One pair's errors (4x4 T_a_b each), or None when the camera stood still."""
    t_gt, t_pred = T_gt[:3, 3], T_pred[:3, 3]
    n_gt, n_pred = np.linalg.norm(t_gt), np.linalg.norm(t_pred)
    if n_gt < 1e-6 or n_pred < 1e-12:
        return None
    return {"rot_err_deg": rotation_angle_deg(T_gt[:3, :3].T @ T_pred[:3, :3]),
            "rot_gt_deg": rotation_angle_deg(T_gt[:3, :3]),
            "dir_err_deg": float(np.degrees(np.arccos(np.clip(t_gt @ t_pred / (n_gt * n_pred), -1.0, 1.0)))),
            "scale": float(n_gt / n_pred)}


def evaluate_pose(priors, source, stride: int = 1, batch: int = 16) -> dict:
    """Medians over consecutive-frame pairs (i, i+1), i = 0, stride, 2·stride, ..."""
    gt = getattr(source, "gt_poses", None)
    if gt is None:
        raise DataError("the input has no ground-truth poses to evaluate PoseNet against")
    starts = list(range(0, len(source) - 1, stride))
    rows = []
    for n in range(0, len(starts), batch):
        chunk = starts[n:n + batch]
        rel = priors.relative_pose([source[i].image for i in chunk], [source[i + 1].image for i in chunk])
        for i, T in zip(chunk, rel.cpu().numpy()):
            r = relative_pose_errors(np.linalg.inv(gt[i]) @ gt[i + 1], T)
            if r:
                rows.append(r)
    if not rows:
        raise DataError("no moving frame pair to evaluate PoseNet on")
    scales = np.array([r["scale"] for r in rows])
    out = {k: float(np.median([r[k] for r in rows])) for k in ("rot_err_deg", "rot_gt_deg", "dir_err_deg")}
    out.update(pairs=len(rows), median_scale=float(np.median(scales)),
               scale_std_over_median=float(np.std(scales) / np.median(scales)))
    return out
