"""Trajectory error with evo.

- `ate`: both trajectories moved to a common origin at frame 0, the estimate
  scaled by the least-squares scale, no rotation: the paper's ATE.
- `ate_sim3`: full Sim(3) Umeyama alignment: the paper's ATE-dagger.
- `ate_se3`: SE(3) Umeyama alignment (what `evo_ape -a` reports).
- `rpe_10m`: translation RPE over 10 m segments after Sim(3) alignment, where the path allows.
- `ate_sim3_true_step_lengths`: ATE-dagger of the estimate with every frame-to-frame step
  given the ground truth's length (directions and rotations kept): what is left without
  scale drift, so ate_sim3 minus it is the share that step lengths cost.
All RMSE in metres of the reference.
"""
from __future__ import annotations

import copy

import numpy as np


def _path(poses):
    from evo.core.trajectory import PosePath3D

    return PosePath3D(poses_se3=[np.asarray(T, dtype=np.float64) for T in poses])


def _ape_rmse(ref, est) -> float:
    from evo.core import metrics

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


def scale_only_alignment(gt_xyz: np.ndarray, est_xyz: np.ndarray) -> float:
    denom = float((est_xyz * est_xyz).sum())
    return float((gt_xyz * est_xyz).sum() / denom) if denom > 0 else 1.0


def with_true_step_lengths(gt_poses: np.ndarray, est_poses: np.ndarray) -> np.ndarray:
    """The estimate rebuilt from its own step directions and rotations with the ground truth's
    step lengths, in the estimate's overall scale (the median ratio of the step lengths)."""
    est = np.array(est_poses, dtype=np.float64, copy=True)
    d_est = np.diff(est[:, :3, 3], axis=0)
    len_est = np.linalg.norm(d_est, axis=1)
    len_gt = np.linalg.norm(np.diff(np.asarray(gt_poses)[:, :3, 3], axis=0), axis=1)
    moving = (len_est > 1e-12) & (len_gt > 1e-12)
    if not moving.any():
        return est
    scale = float(np.median(len_est[moving] / len_gt[moving]))
    unit = np.where(len_est[:, None] > 1e-12, d_est / np.maximum(len_est, 1e-12)[:, None], 0.0)
    steps = unit * (scale * len_gt)[:, None]
    est[1:, :3, 3] = est[0, :3, 3] + np.cumsum(steps, axis=0)
    return est


def trajectory_errors(gt_poses: np.ndarray, est_poses: np.ndarray) -> dict:
    """Errors of est against gt, both (N, 4, 4) T_world_cam, frame-aligned."""
    from evo.core import geometry, metrics

    gt_poses, est_poses = np.asarray(gt_poses), np.asarray(est_poses)
    if gt_poses.shape != est_poses.shape:
        raise ValueError(f"trajectories differ in length: {len(gt_poses)} ground truth vs {len(est_poses)} estimated")
    if not np.all(np.isfinite(est_poses)):
        raise ValueError("estimated trajectory contains NaN or infinite values")
    ref = _path(gt_poses)
    out: dict = {"frames": int(len(gt_poses))}
    gt_xyz = gt_poses[:, :3, 3]
    out["path_length_m"] = float(np.linalg.norm(np.diff(gt_xyz, axis=0), axis=1).sum())

    # Scale-only: both trajectories put at the same origin (frame 0), then one scale, no rotation.
    g, e = gt_xyz - gt_xyz[0], est_poses[:, :3, 3] - est_poses[0, :3, 3]
    s = scale_only_alignment(g, e)
    out["ate"] = float(np.sqrt(((g - s * e) ** 2).sum(1).mean()))
    out["scale"] = s
    aligned = (("ate_sim3", est_poses, {"correct_scale": True}), ("ate_se3", est_poses, {}),
               ("ate_sim3_true_step_lengths", with_true_step_lengths(gt_poses, est_poses), {"correct_scale": True}))
    for name, poses, kwargs in aligned:
        est = copy.deepcopy(_path(poses))
        try:
            _, _, scale = est.align(ref, **kwargs)
            out[name] = _ape_rmse(ref, est)
            if name == "ate_sim3":
                out["sim3_scale"] = float(scale)  # ground truth per estimate unit: 1 for a metric estimate
        except geometry.GeometryException as exc:  # e.g. a perfectly straight trajectory
            out[name] = float("nan")
            out.setdefault("notes", []).append(f"{name}: {exc}")
    out["rpe_10m"] = None
    if out["path_length_m"] > 20.0:
        est = copy.deepcopy(_path(est_poses))
        try:
            est.align(ref, correct_scale=True)
            rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta=10.0, delta_unit=metrics.Unit.meters,
                              all_pairs=False)
            rpe.process_data((ref, est))
            out["rpe_10m"] = float(rpe.get_statistic(metrics.StatisticsType.rmse))
        except Exception as exc:  # noqa: BLE001 - evo raises several types for short paths
            out.setdefault("notes", []).append(f"rpe_10m: {exc}")
    if out["path_length_m"] > 0:
        out["ate_sim3_percent_of_path"] = 100.0 * out["ate_sim3"] / out["path_length_m"]
    return out


def load_trajectory(path, fmt: str) -> tuple[np.ndarray | None, np.ndarray]:
    """(stamps in seconds or None, poses) from a KITTI or TUM file."""
    from sginit_ros.data.trajectory_io import read_kitti_poses, read_tum

    if fmt == "kitti":
        return None, read_kitti_poses(path)
    if fmt == "tum":
        return read_tum(path)
    raise ValueError(f"unknown trajectory format {fmt!r}: kitti or tum")


def evaluate_files(gt_file, est_file, fmt: str, max_diff: float = 0.01) -> dict:
    """Errors between two trajectory files; TUM files are associated by stamp."""
    gt_t, gt = load_trajectory(gt_file, fmt)
    est_t, est = load_trajectory(est_file, fmt)
    if fmt == "tum":
        from evo.core import sync
        from evo.core.trajectory import PoseTrajectory3D

        a = PoseTrajectory3D(poses_se3=list(gt), timestamps=gt_t)
        b = PoseTrajectory3D(poses_se3=list(est), timestamps=est_t)
        a, b = sync.associate_trajectories(a, b, max_diff=max_diff)
        gt, est = np.stack(a.poses_se3), np.stack(b.poses_se3)
    return trajectory_errors(gt, est)
