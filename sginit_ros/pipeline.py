"""`sginit run`: a recording in, trajectory files, depth, plots and metrics out.

A readable list of steps, KISS-ICP style: open the source, run the VO over
every frame, write results, evaluate against ground truth when it exists.
"""
from __future__ import annotations

import json
import resource
import shutil
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sginit_ros.config import INIT_MODES, SginitConfig, dump_yaml
from sginit_ros.data.frame import DataError
from sginit_ros.data.trajectory_io import write_trajectory


def open_source(path: str | Path, sequence: str = "00", camera: str | int = 2, image_topic: str | None = None):
    """KITTI folder or rosbag2 (directory or bare .mcap), chosen from what the path holds."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"input {path} does not exist")
    if path.is_file() or (path / "metadata.yaml").is_file():
        from sginit_ros.data.bag import BagSource

        return BagSource(path, image_topic=image_topic)
    if (path / "color").is_dir() and (path / "intrinsics.txt").is_file():
        from sginit_ros.data.rgbd_folder import RgbdFolder

        return RgbdFolder(path)
    from sginit_ros.data.kitti import KittiOdometry

    if (path / "image_l").is_dir() and str(camera) == "2":
        camera = "l"
    return KittiOdometry(path, sequence, int(camera) if str(camera).isdigit() else camera)


def prepare_output(out: Path, force: bool) -> None:
    if out.exists() and any(out.iterdir()):
        if not force:
            raise DataError(f"output folder {out} is not empty; pass --force to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


PRIOR_MODES = {  # mode -> SGInit arguments (paper Tables I, IV, V)
    "sginit": dict(use_depth=True, use_pose=True),
    "sginit_warmup_only": dict(use_depth=True, use_pose=True, warmup_only=True),
    "depth_only": dict(use_depth=True, use_pose=False),
    "pose_only": dict(use_depth=False, use_pose=True),
}


def load_priors(cfg: SginitConfig):
    from sginit_ros.priors.api import Priors

    if not cfg.init.priors_path:
        raise DataError(f"init mode {cfg.init.mode!r} needs a priors checkpoint: pass --priors CKPT "
                        "(config init.priors_path)")
    return Priors.from_file(cfg.init.priors_path, cfg.device, cfg.init.priors_precision)


def set_engine_threads(cfg: SginitConfig, auto: int) -> None:
    """torch's CPU threads for the engine: cfg.engine_threads, or `auto` when that is 0
    (0 here too: leave torch's default). The engine's tensors are small: where other
    threads compete for the cores, torch's spinning worker threads cost more than they add."""
    n = cfg.engine_threads or auto
    if n > 0:
        import torch

        torch.set_num_threads(n)


def build_vo(cfg: SginitConfig, priors=None):
    """The VisualOdometry a configuration describes (shared by `sginit run` and vo_node)."""
    from sginit_ros.frontend.initializers import DefaultInit, SGInit
    from sginit_ros.frontend.vo import VisualOdometry

    mode = cfg.init.mode
    if mode in ("default", "default_cv"):
        return VisualOdometry(cfg.frontend, DefaultInit(constant_velocity=mode == "default_cv"))
    if mode in PRIOR_MODES:
        init = SGInit(priors if priors is not None else load_priors(cfg), **PRIOR_MODES[mode])
        init.name = mode
        return VisualOdometry(cfg.frontend, init)
    if mode == "posenet_only":
        from sginit_ros.frontend.posenet_odometry import PoseNetOdometry

        return PoseNetOdometry(priors if priors is not None else load_priors(cfg),
                               (cfg.frontend.image_height, cfg.frontend.image_width))
    raise DataError(f"unknown init mode {mode!r} (available: {', '.join(INIT_MODES)})")


def run_vo(source, cfg: SginitConfig, progress=None, vo=None, log=None):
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


def _sim3_aligned_xyz(est: np.ndarray, gt: np.ndarray) -> np.ndarray | None:
    from evo.core.trajectory import PosePath3D

    e = PosePath3D(poses_se3=list(est))
    try:
        e.align(PosePath3D(poses_se3=list(gt)), correct_scale=True)
    except Exception:  # noqa: BLE001 - degenerate alignment: the caller plots unaligned
        return None
    return e.positions_xyz


def plot_trajectories(path: Path, estimates: dict[str, np.ndarray], gt: np.ndarray | None, title: str) -> None:
    """Top view (x, z) of one or more estimates, each Sim(3)-aligned to the ground truth when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 6))
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="ground truth")
    colours = ("tab:orange", "tab:blue", "tab:green", "tab:red", "tab:purple")
    for n, (name, est) in enumerate(estimates.items()):
        xyz = _sim3_aligned_xyz(est, gt) if gt is not None else None
        if xyz is None:
            xyz, how = est[:, :3, 3], "" if gt is None else " (not aligned)"
        else:
            how = " (Sim(3)-aligned)"
        ax.plot(xyz[:, 0], xyz[:, 2], "-", color=colours[n % len(colours)], lw=1.5, label=name + how)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_trajectory(path: Path, est: np.ndarray, gt: np.ndarray | None, title: str) -> None:
    plot_trajectories(path, {"estimate": est}, gt, title)


def run_pipeline(source, out: Path, cfg: SginitConfig, force: bool = False, progress=None,
                 adapt_steps: int = 0, log=print) -> dict:
    """adapt_steps > 0: first fine-tune the priors on this recording (priors modes only)."""
    out = Path(out)
    if adapt_steps and cfg.init.mode not in PRIOR_MODES and cfg.init.mode != "posenet_only":
        raise DataError(f"--adapt-priors needs a priors mode, not init mode {cfg.init.mode!r}")
    vo = build_vo(cfg)  # a bad mode or checkpoint fails before the output folder exists
    prepare_output(out, force)
    adaptation = None
    if adapt_steps:
        from sginit_ros.priors.adapt import adapt_priors

        adaptation = adapt_priors(source, cfg.init.priors_path, out / "adapted_priors.pt", adapt_steps,
                                  cfg.device, log=log)
        cfg = replace(cfg, init=replace(cfg.init, priors_path=str(out / "adapted_priors.pt")))
        vo = build_vo(cfg)
    (out / "config.yaml").write_text(dump_yaml(cfg))
    set_engine_threads(cfg, auto=0)
    vo, traj, timing, statuses = run_vo(source, cfg, progress, vo, log=log)
    if adaptation:
        timing["adapt_seconds"] = adaptation["adapt_seconds"]
    write_trajectory(out / "trajectory_tum.txt", out / "trajectory_kitti.txt", traj.stamps_ns, traj.T_world_cam)
    depths = vo.keyframe_depths()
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
    if gt is not None and len(gt) == len(traj.T_world_cam):
        from sginit_ros.eval.trajectory_metrics import trajectory_errors

        metrics = trajectory_errors(gt, traj.T_world_cam)
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
        summary["metrics"] = {k: metrics[k] for k in ("ate", "ate_sim3", "ate_se3", "rpe_10m", "path_length_m")}
    plot_trajectory(out / "trajectory.png", traj.T_world_cam, gt if gt is not None and len(gt) == len(traj.T_world_cam)
                    else None, f"sginit run ({cfg.init.mode})")
    return summary
