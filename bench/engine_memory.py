#!/usr/bin/env python3
"""VO engine memory over a long drive, as JSON: resident memory (RSS) of this process
at checkpoints, keyframes so far and frames/s of the engine alone (rendering is not
timed), so "memory flat between 500 and 2000 frames" can be checked. With
--set frontend.final_global_ba=true the run ends with the global BA (peak RSS includes it).

A drive of --loop-frames frames is rendered once and played forwards and backwards
(the camera stops and reverses at each end), so the frames and the renderer take fixed
memory and any growth is the engine's: the per-frame record and each retired keyframe's
pose and BA-grid depth, kept for the final trajectory. Each checkpoint also gives the RSS
after malloc_trim(0) (what vo_node does on a timer): without the freed holes glibc keeps.

  .venv/bin/python bench/engine_memory.py --frames 2000 --checkpoints 500 1000 1500 2000
"""
import argparse
import json
import os
import resource
import time

import numpy as np

from ros_latency import rss_mb  # this folder's scripts: current RSS from /proc

from sginit_ros.allocator import release_free_memory
from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.cpu_info import machine_summary
from sginit_ros.data.frame import Frame
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.engine import build_vo
from sginit_ros.eval.trajectory_metrics import trajectory_errors


def ping_pong(n: int, total: int) -> np.ndarray:
    """Frame indices 0..n-1, n-2..0, 1..n-1, ... for `total` frames."""
    if n == 1:
        return np.zeros(total, dtype=int)
    period = np.concatenate([np.arange(n), np.arange(n - 2, 0, -1)])
    return np.resize(period, total)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="urban")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--checkpoints", type=int, nargs="+", default=[500, 1000, 1500, 2000])
    ap.add_argument("--loop-frames", type=int, default=200, help="rendered frames, played back and forth")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides KEY=VALUE (YAML values)")
    ap.add_argument("--live", action="store_true",
                    help="retired keyframes keep their pose only, as in vo_node (no keyframes.npz to write)")
    args = ap.parse_args()
    import yaml

    overrides = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.set)}
    cfg = from_flat(overrides, base=SginitConfig())
    source = SyntheticSource(args.preset, frames=args.loop_frames, seed=args.seed,
                             size=(cfg.frontend.image_height, cfg.frontend.image_width))
    images = [source[i].image for i in range(len(source))]
    order = ping_pong(len(images), args.frames)
    dt_ns = int(np.median(np.diff(source.stamps_ns))) if len(images) > 1 else 100_000_000
    vo = build_vo(cfg, keep_retired_depth=not args.live)
    checkpoints, engine_s = [], 0.0
    wanted = sorted(c for c in set(args.checkpoints) if 0 < c <= args.frames)
    for n, i in enumerate(order):
        frame = Frame(images[i], n * dt_ns, source.K.copy(), n)
        t = time.perf_counter()
        vo.track(frame)
        engine_s += time.perf_counter() - t
        if wanted and n + 1 == wanted[0]:
            wanted.pop(0)
            rss = round(rss_mb(os.getpid()), 1)
            # what the engine holds, without the holes glibc keeps in freed heap (vo_node trims on a timer)
            release_free_memory()
            checkpoints.append({"frames": n + 1, "rss_mb": rss, "rss_after_trim_mb": round(rss_mb(os.getpid()), 1),
                                "keyframes": vo.keyframe_count, "engine_fps": round((n + 1) / engine_s, 2)})
            print(json.dumps(checkpoints[-1]), flush=True)
    t = time.perf_counter()
    refined = vo.refine_globally()  # with frontend.final_global_ba: its peak is in peak_rss_mb
    global_ba_s = round(time.perf_counter() - t, 1) if refined is not None else None
    traj = vo.finish()
    err = trajectory_errors(source.gt_poses[order], traj.T_world_cam)
    growth = None
    if len(checkpoints) >= 2:
        first, last = checkpoints[0], checkpoints[-1]
        growth = {key: round((last[key] - first[key]) / (last["frames"] - first["frames"]) * 1000, 2)
                  for key in ("rss_mb", "rss_after_trim_mb")}
    print(json.dumps({"machine": machine_summary(), "sequence": f"{args.preset}/{args.seed}", "loop_frames": len(images), "frames": args.frames,
                      "overrides": overrides, "live": args.live,
                      "checkpoints": checkpoints, "rss_growth_mb_per_1000_frames": growth,
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                      "global_ba_s": global_ba_s, "lost": vo.lost_count, "ate_sim3": round(err["ate_sim3"], 3),
                      "ate_sim3_pct": round(100 * err["ate_sim3"] / max(err["path_length_m"], 1e-9), 3)}, indent=2))


if __name__ == "__main__":
    main()
