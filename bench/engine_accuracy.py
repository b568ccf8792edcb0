#!/usr/bin/env python3
"""VO engine accuracy and speed, as JSON: ATE (scale-only), ATE-dagger (Sim(3)),
ATE-dagger as % of path, keyframes, frames/s of the engine (frames are rendered or
decoded before timing; the final global BA, when configured, is timed too), peak RSS (the frames
included), per sequence, plus medians per preset.

Sequences: synthetic presets (rendered in memory; seeds 1-3 are the benchmark
seeds, never used to train the priors) and ../shared/data/kitti_seq_a.
Targets: urban 200 frames ATE-dagger <= 1% of path; kitti_seq_a
ATE-dagger <= 0.05 m and scale-only <= 0.40 m; >= 10 frames/s at 192x640.

  .venv/bin/python bench/engine_accuracy.py --presets urban --seeds 1 2 3 --frames 200 --kitti
  .venv/bin/python bench/engine_accuracy.py ... --global-ba fast    (as `sginit run --global-ba fast`)
"""
import argparse
import json
import resource
import statistics
import time
from pathlib import Path

from sginit_ros.config import GLOBAL_BA_PROFILES, SginitConfig, from_flat
from sginit_ros.cpu_info import machine_summary
from sginit_ros.engine import build_vo
from sginit_ros.eval.trajectory_metrics import trajectory_errors

KITTI = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kitti_seq_a"


def run(source, cfg) -> dict:
    frames = list(source)  # rendered or decoded before the clock starts: the engine's fps alone
    vo = build_vo(cfg)
    t = time.perf_counter()
    for frame in frames:
        vo.track(frame)
    vo.refine_globally()  # a no-op unless frontend.final_global_ba
    traj = vo.finish()
    seconds = time.perf_counter() - t
    err = trajectory_errors(source.gt_poses, traj.T_world_cam)
    return {"frames": len(traj.stamps_ns), "keyframes": int(traj.is_keyframe.sum()), "lost": vo.lost_count,
            "ate": round(err["ate"], 4), "ate_sim3": round(err["ate_sim3"], 4),
            "ate_sim3_pct": round(100 * err["ate_sim3"] / max(err["path_length_m"], 1e-9), 3),
            "ate_sim3_true_step_lengths": round(err["ate_sim3_true_step_lengths"], 4),
            "path_m": round(err["path_length_m"], 1), "fps": round(len(traj.stamps_ns) / seconds, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="*", default=["urban"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--kitti", action="store_true", help="also ../shared/data/kitti_seq_a")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides KEY=VALUE (YAML values)")
    ap.add_argument("--global-ba", choices=sorted(GLOBAL_BA_PROFILES), default=None,
                    help="finish each run with the final global BA of `sginit run --global-ba PROFILE`")
    args = ap.parse_args()
    import yaml

    overrides = dict(GLOBAL_BA_PROFILES[args.global_ba]) if args.global_ba else {}
    overrides.update({k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.set)})
    cfg = from_flat(overrides, base=SginitConfig())
    size = (cfg.frontend.image_height, cfg.frontend.image_width)
    from sginit_ros.data.synthetic import SyntheticSource

    rows = []
    for preset in args.presets:
        for seed in args.seeds:
            src = SyntheticSource(preset, frames=args.frames, seed=seed, size=size)
            rows.append({"sequence": f"{preset}/{seed}", **run(src, cfg)})
    if args.kitti:
        from sginit_ros.data.sources import open_source

        rows.append({"sequence": "kitti_seq_a", **run(open_source(KITTI, camera="l"), cfg)})
    summary = {}
    for preset in args.presets:
        mine = [r for r in rows if r["sequence"].startswith(preset + "/")]
        summary[preset] = {k: statistics.median(r[k] for r in mine) for k in ("ate_sim3_pct", "ate_sim3", "fps")}
    print(json.dumps({"machine": machine_summary(), "size": f"{size[0]}x{size[1]}", "overrides": overrides, "sequences": rows,
                      "median_by_preset": summary,
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}, indent=2))


if __name__ == "__main__":
    main()
