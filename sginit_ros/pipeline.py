"""`sginit run`: a recording in, trajectory files, depth, plots and metrics out.

A readable list of steps, KISS-ICP style: open the source, run the VO over
every frame, write results, evaluate against ground truth when it exists.
"""
from __future__ import annotations

import json
import resource
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from sginit_ros.config import SginitConfig, dump_yaml
from sginit_ros.data.frame import DataError
from sginit_ros.data.trajectory_io import write_trajectory
from sginit_ros.engine import build_vo, set_engine_threads
from sginit_ros.modes import init_mode, resolve_auto
from sginit_ros.priors.shipped import resolve_priors_path


def run_vo(source, cfg: SginitConfig, progress=None, vo=None, log=None, view=None):
    """Every frame of source through the engine (built from cfg unless given), then the final
    global BA when configured; returns the engine, the trajectory, timing and status counts.
    view: a FoxgloveView shown each frame (untimed)."""
    vo = vo or build_vo(cfg)  # a bad mode or checkpoint fails here, before any frame
    frame_ms = []
    statuses = {}
    for frame in source:
        t = time.perf_counter()
        result = vo.track(frame)
        frame_ms.append(1000 * (time.perf_counter() - t))
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
        if progress:
            progress(frame.index)
        if view is not None:
            show(view, vo, frame, result)
    t = time.perf_counter()
    vo.refine_globally(log)  # a no-op unless frontend.final_global_ba
    trajectory = vo.finish()
    finish_ms = 1000 * (time.perf_counter() - t)
    timing = {
        "frames": len(frame_ms),
        "fps": len(frame_ms) / max(1e-9, sum(frame_ms) / 1000),
        "median_frame_ms": float(np.median(frame_ms)) if frame_ms else 0.0,
        "p95_frame_ms": float(np.percentile(frame_ms, 95)) if frame_ms else 0.0,
        "finish_ms": finish_ms,  # the final global BA, when configured, and the trajectory
        "fps_end_to_end": len(frame_ms) / max(1e-9, (sum(frame_ms) + finish_ms) / 1000),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "frame_ms": [round(v, 2) for v in frame_ms],
    }
    return vo, trajectory, timing, statuses


def to_metres(vo, traj, depths: dict, height_m: float, skip: int = 0, log=None) -> dict:
    """Trajectory and keyframe depths (in place) in metres by the camera's height above the road
    (frontend/metric_scale.py), measured on the keyframes after each session's first `skip` (the
    warm-up's, whose depth the flat start still shapes), each refined photometrically where it
    still holds its image (the final global BA's keyframes do, and the window's); the scale found,
    or None where no keyframe showed a road."""
    from sginit_ros.frontend.metric_scale import RoadView, metric_scale

    K_ba = getattr(vo, "K_ba", None)
    keyframes = sorted(getattr(vo, "keyframes", {}).values(), key=lambda kf: kf.id)
    by_frame = {kf.frame_index: kf for kf in keyframes}
    sessions: dict[int, list[int]] = {}
    for kf in keyframes:
        sessions.setdefault(kf.session, []).append(kf.id)
    warmup = {kid for ids in sessions.values() for kid in ids[:skip]}
    views, measured = [], []
    for k in sorted(depths):
        kf = by_frame.get(k)
        image = None if kf is None else kf.image
        views.append(RoadView(depths[k], image, None if image is None else kf.G.numpy(), 0 if kf is None else kf.session))
        measured.append(kf.id not in warmup if kf is not None else len(views) > skip)  # (no keyframes: by position)
    if any(measured):
        views = [v for v, m in zip(views, measured) if m]
    found = metric_scale(views, K_ba.numpy(), height_m, K=getattr(vo, "K_full", None)) \
        if K_ba is not None and views else {"metres_per_map_unit": None}
    scale = found["metres_per_map_unit"]
    if scale is None:
        if log:
            why = "no keyframe showed a road plane" if depths else "this mode keeps no keyframe depth"
            log(f"metric scale: {why}; the trajectory stays in map units")
        return {"metres_per_map_unit": None, "keyframes": 0, "refined_keyframes": 0, "camera_height_m": height_m}
    traj.T_world_cam[:, :3, 3] *= scale
    for k in depths:
        depths[k] = depths[k] / scale
    return {**found, "camera_height_m": height_m}


def show(view, vo, frame, result) -> None:
    """One result in the live view: the frame, and on a keyframe the path and its depth."""
    from sginit_ros.data.ros_types import depth_from_inv_depth

    view.frame(frame.stamp_ns, frame.image, result.T_world_cam, "camera")
    if result.is_keyframe:
        depth = None if result.inv_depth is None else depth_from_inv_depth(result.inv_depth)
        view.keyframes(frame.stamp_ns, vo.keyframe_history(1024), depth, "camera")


def run_pipeline(source, output: Path | Callable[[], Path], cfg: SginitConfig, progress=None, adapt_steps: int = 0,
                 log=None, view=None) -> dict:
    """Everything `sginit run` writes, into the folder `output` (or the one output() makes, after
    the engine is built: a bad mode or checkpoint leaves no folder behind). adapt_steps > 0:
    first fine-tune the priors on this recording (priors modes only). log(str): told of the long steps."""
    if adapt_steps and not init_mode(cfg.init.mode).needs_priors:
        raise DataError(f"--adapt-priors needs a priors mode, not init mode {cfg.init.mode!r}")
    cfg = resolve_auto(cfg)
    vo = build_vo(cfg)
    out = Path(output() if callable(output) else output)
    adaptation = None
    if adapt_steps:
        from sginit_ros.training.adapt import adapt_priors

        adaptation = adapt_priors(source, resolve_priors_path(cfg.init.priors_path), out / "adapted_priors.pt",
                                  adapt_steps, cfg.device, log=log or (lambda _m: None))
        cfg = replace(cfg, init=replace(cfg.init, priors_path=str(out / "adapted_priors.pt")))
        vo = build_vo(cfg)
    (out / "config.yaml").write_text(dump_yaml(cfg))
    set_engine_threads(cfg)
    vo, traj, timing, statuses = run_vo(source, cfg, progress, vo, log=log, view=view)
    if adaptation:
        timing["adapt_seconds"] = adaptation["adapt_seconds"]
    depths = vo.keyframe_depths()
    metric = to_metres(vo, traj, depths, cfg.scale.camera_height_m, cfg.frontend.warmup_keyframes, log) \
        if cfg.scale.camera_height_m > 0 else None
    write_trajectory(out / "trajectory_tum.txt", out / "trajectory_kitti.txt", traj.stamps_ns, traj.T_world_cam)
    np.savez_compressed(out / "keyframes.npz", frame_index=np.array(sorted(depths), dtype=np.int64),
                        inv_depth=np.stack([depths[k] for k in sorted(depths)]) if depths else np.zeros((0, 1, 1)))
    (out / "timing.json").write_text(json.dumps(timing, indent=2))
    gt = getattr(source, "gt_poses", None)
    summary = {"output": str(out), "frames": timing["frames"], "keyframes": int(traj.is_keyframe.sum()),
               "fps": round(timing["fps"], 2), "fps_end_to_end": round(timing["fps_end_to_end"], 2),
               "peak_rss_mb": round(timing["peak_rss_mb"], 1),
               "status_counts": statuses, "lost_events": vo.lost_count}
    if adaptation:
        summary["adaptation"] = {k: adaptation[k] for k in ("steps", "first_loss", "last_loss", "adapt_seconds")}
    if metric is not None:
        summary["metric_scale"] = metric
    has_gt = gt is not None and len(gt) == len(traj.T_world_cam)
    if has_gt:
        from sginit_ros.eval.trajectory_metrics import trajectory_errors

        metrics = trajectory_errors(gt, traj.T_world_cam)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        summary["metrics"] = {k: metrics.get(k) for k in ("ate", "ate_sim3", "ate_se3", "rpe_10m", "path_length_m",
                                                           "sim3_scale")}
    from sginit_ros.eval.plots import plot_trajectories

    plot_trajectories(out / "trajectory.png", {"estimate": traj.T_world_cam}, gt if has_gt else None,
                      f"sginit run ({cfg.init.mode})")
    return summary
