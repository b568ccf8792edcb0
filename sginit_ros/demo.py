"""`sginit demo`: the most complete end-to-end path of the package, on an
embedded held-out synthetic drive (no arguments, no downloads).

render (KITTI layout) -> kitti2bag (rosbag2/MCAP) -> BagSource read-back
checked against the folder -> photometric check of the ground truth -> previews
-> the VO on the bag with the default initialisation and, with the shipped demo
priors, with SG-Init and with its depth prior alone (depth_only): TUM/KITTI trajectory files, an ATE table, a plot of both
runs against ground truth (trajectories.png), a depth figure (depth.png) and a
bag of each run's outputs (Odometry, Path, keyframe depth, ground truth).
"""
from __future__ import annotations

import json
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from sginit_ros.data.bag import BagSource
from sginit_ros.data.bag_writer import write_frames_to_bag
from sginit_ros.data.kitti import KittiOdometry
from sginit_ros.data.kitti_writer import write_synthetic_kitti
from sginit_ros.eval.photometric import perturbation, warp_error
from sginit_ros.priors.shipped import DEMO_PRIORS

DEMO_PRESET = "turns"  # starts with a sharp turn at speed: the case SG-Init is for
DEMO_SEED = 9001  # held out: no benchmark or training uses it


@contextmanager
def _no_progress(_total, _desc):
    yield None


def _check_round_trip(folder: KittiOdometry, bag: BagSource) -> dict:
    n = 0
    max_px = 0
    max_k = 0.0
    for a, b in zip(folder, bag):
        if a.stamp_ns != b.stamp_ns:
            raise AssertionError(f"stamp mismatch at frame {a.index}")
        max_px = max(max_px, int(np.abs(a.image.astype(int) - b.image.astype(int)).max()))
        max_k = max(max_k, float(np.abs(a.K - b.K).max()))
        n += 1
    gt_err = float(np.abs(folder.gt_poses - bag.gt_poses).max())
    return {"frames": n, "max_pixel_difference": max_px, "max_K_difference": max_k,
            "max_pose_difference": gt_err, "ok": n == len(folder) and max_px == 0 and max_k < 1e-9
            and gt_err < 1e-9}


def _photometric(folder: KittiOdometry, pairs: list[int]) -> dict:
    true_err, bad_err = [], []
    for i in pairs:
        a, b = folder[i], folder[i + 1]
        d_a, d_b = folder.depth(i), folder.depth(i + 1)
        mov = folder.moving_mask(i)
        P = folder.gt_poses
        true_err.append(warp_error(a.image, d_a, b.image, d_b, a.K, P[i], P[i + 1], mov)["mean_abs_error"])
        bad_err.append(warp_error(a.image, d_a, b.image, d_b, a.K, P[i], P[i + 1], mov,
                                  T_error=perturbation(1.0))["mean_abs_error"])
    return {"pairs": len(pairs), "gt_pose_error_grey": round(float(np.median(true_err)), 3),
            "perturbed_1deg_error_grey": round(float(np.median(bad_err)), 3)}


def _write_preview(folder: KittiOdometry, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = [0, len(folder) // 2, len(folder) - 1]
    fig, axes = plt.subplots(len(idx) + 1, 2, figsize=(12, 2.2 * (len(idx) + 1)),
                             gridspec_kw={"width_ratios": [1, 1]})
    for row, i in enumerate(idx):
        depth = folder.depth(i)
        inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-3), 0.0)
        axes[row, 0].imshow(folder[i].image)
        axes[row, 0].set_title(f"frame {i}")
        axes[row, 1].imshow(inv, cmap="magma")
        axes[row, 1].set_title(f"ground-truth inverse depth, frame {i}")
        for ax in axes[row]:
            ax.axis("off")
    xyz = folder.gt_poses[:, :3, 3]
    ax = axes[-1, 0]
    ax.plot(xyz[:, 0], xyz[:, 2], "-", lw=2)
    ax.plot(xyz[0, 0], xyz[0, 2], "go", label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m] (forward)")
    ax.set_title("ground-truth trajectory (top view)")
    ax.legend()
    axes[-1, 1].axis("off")
    fig.tight_layout()
    path = out / "preview.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _run_vo(run: Path, progress_factory, frames: int, mode: str) -> dict:
    from sginit_ros.config import SginitConfig, from_flat, with_global_ba
    from sginit_ros.pipeline import run_pipeline
    from sginit_ros.results import explicit_folder

    cfg = with_global_ba(from_flat({"init.mode": mode, "init.priors_path": str(DEMO_PRIORS) if mode != "default"
                                    else ""}, base=SginitConfig()), None)  # (as `sginit run` finishes)
    with progress_factory(frames, f"vo ({mode})") as step, BagSource(run / "drive_bag") as bag:
        return run_pipeline(bag, explicit_folder(run / f"vo_{mode}"), cfg, progress=step,
                            log=lambda m: print(m, file=sys.stderr))


def _outputs_of(run_dir: Path) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """(stamps_ns, T_world_cam, keyframe inverse depth by frame) of a finished run folder."""
    from sginit_ros.data.trajectory_io import read_tum

    stamps_s, poses = read_tum(run_dir / "trajectory_tum.txt")
    with np.load(run_dir / "keyframes.npz") as z:
        depths = {int(i): d for i, d in zip(z["frame_index"], z["inv_depth"])}
    return np.round(np.asarray(stamps_s) * 1e9).astype(np.int64), poses, depths


def _write_depth_png(folder: KittiOdometry, run: Path, outputs: dict) -> Path:
    """A mid-drive keyframe: image, ground truth, each run's map depth and DepthNet's prior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(outputs.values()))[2]
    frame = sorted(first)[len(first) // 2]
    gt = folder.depth(frame)
    panels = [("image", folder[frame].image, None), ("ground truth inverse depth",
                                                     np.where(gt > 0, 1.0 / np.maximum(gt, 1e-3), 0.0), "magma")]
    for mode, (_, _, depths) in outputs.items():
        k = min(depths, key=lambda i: abs(i - frame))
        panels.append((f"{mode}: map inverse depth, keyframe {k} (scale free)", depths[k], "magma"))
    if DEMO_PRIORS.is_file():
        from sginit_ros.priors.api import Priors

        panels.append(("DepthNet prior inverse depth", Priors.from_file(DEMO_PRIORS).inv_depth(
            folder[frame].image, size=gt.shape)[0, 0].numpy(), "magma"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.3 * len(panels)))
    for ax, (title, img, cmap) in zip(axes, panels):
        ax.imshow(img, cmap=cmap, aspect="auto")
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.tight_layout()
    path = run / "depth.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _table(runs: dict) -> str:
    rows = ["| init | ATE (m) | ATE-dagger (m) | keyframes | frames/s |", "|---|---|---|---|---|"]
    for mode, r in runs.items():
        m = r.get("metrics", {})
        rows.append(f"| {mode} | {m.get('ate', float('nan')):.3f} | {m.get('ate_sim3', float('nan')):.3f} | "
                    f"{r['keyframes']} | {r['fps_end_to_end']} |")
    return "\n".join(rows)


def report(summary: dict) -> str:
    """What a person reads at the end of `sginit demo` (the whole summary is summary.json)."""
    d, rt, ph = summary["drive"], summary["bag_round_trip"], summary["ground_truth_photometric_check"]
    lines = [f"sginit demo: {d['preset']} drive (seed {d['seed']}), {d['frames']} frames, {d['path_length_m']:.1f} m",
             f"  bag round trip: {'ok' if rt['ok'] else 'FAILED'} ({rt['frames']} frames, largest pixel difference "
             f"{rt['max_pixel_difference']})",
             f"  ground truth photometric check: {ph['gt_pose_error_grey']} grey levels "
             f"(a pose 1 degree off: {ph['perturbed_1deg_error_grey']})", "",
             "ATE: scale-aligned; ATE-dagger: Sim(3)-aligned; frames/s end to end (final global BA included)",
             summary["ate_table"], "",
             f"figures:  {summary['trajectories_png']}", f"          {summary['depth_png']}",
             f"          {summary['preview_png']}", f"outputs:  {summary['output']} (TUM/KITTI files and a results "
             "bag per run, which Foxglove opens as it is)", f"summary:  {summary['summary_json']}",
             f"took {summary['seconds']} s"]
    if summary.get("note"):
        lines.insert(1, f"  note: {summary['note']}")
    return "\n".join(lines)


def run_demo(run: Path, frames: int = 60, progress_factory=None) -> dict:
    """Everything into the (new, empty) folder `run`. progress_factory(total, desc) is a context
    manager yielding a per-frame callback."""
    progress_factory = progress_factory or _no_progress
    run = Path(run)
    t0 = time.perf_counter()
    kwargs = dict(preset=DEMO_PRESET, frames=frames, seed=DEMO_SEED, size=(192, 640))
    with progress_factory(frames, "render") as step:
        synth = write_synthetic_kitti(run / "kitti", kwargs, progress=step)
    t_render = time.perf_counter() - t0

    folder = KittiOdometry(run / "kitti", "00", 2)
    with progress_factory(frames, "kitti2bag") as step:
        bag_summary = write_frames_to_bag(folder, run / "drive_bag", "mcap", progress=step)
    with BagSource(run / "drive_bag") as bag:
        round_trip = _check_round_trip(folder, bag)
    photometric = _photometric(folder, list(range(0, frames - 1, max(1, frames // 6))))
    preview = _write_preview(folder, run)
    # depth_only too: it separates what the depth prior and the pose prior each bring
    modes = ["default"] + (["sginit", "depth_only"] if DEMO_PRIORS.is_file() else [])
    runs = {mode: _run_vo(run, progress_factory, frames, mode) for mode in modes}
    table = _table(runs)
    (run / "ate_table.md").write_text(table + "\n")
    from sginit_ros.data.bag_writer import write_results_to_bag
    from sginit_ros.eval.plots import plot_trajectories

    outputs = {mode: _outputs_of(run / f"vo_{mode}") for mode in modes}
    result_bags = {mode: write_results_to_bag(run / f"vo_{mode}" / "results_bag", *outputs[mode],
                                              gt_poses=folder.gt_poses) for mode in modes}
    ate = {m: r.get("metrics", {}).get("ate_sim3", float("nan")) for m, r in runs.items()}
    plot_trajectories(run / "trajectories.png", {f"{m} (ATE† {ate[m]:.2f} m)": outputs[m][1] for m in modes},
                      folder.gt_poses, f"{DEMO_PRESET} seed {DEMO_SEED}: estimates vs ground truth")
    depth_png = _write_depth_png(folder, run, outputs)
    summary = {
        "output": str(run),
        "drive": {"preset": DEMO_PRESET, "seed": DEMO_SEED, "frames": frames,
                  "path_length_m": synth["path_length_m"], "render_fps": round(frames / t_render, 2)},
        "bag": bag_summary,
        "bag_round_trip": round_trip,
        "ground_truth_photometric_check": photometric,
        "preview_png": str(preview),
        "trajectories_png": str(run / "trajectories.png"),
        "depth_png": str(depth_png),
        "vo": runs,
        "result_bags": result_bags,
        "ate_table": table,
        "seconds": round(time.perf_counter() - t0, 1),
        "note": None if DEMO_PRIORS.is_file() else f"no demo priors at {DEMO_PRIORS}: default initialisation only",
        "summary_json": str(run / "summary.json"),
    }
    (run / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary
