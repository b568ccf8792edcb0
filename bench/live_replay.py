#!/usr/bin/env python3
"""vo_node's live schedule without ROS: each drive's frames offered to track() at --rate Hz (a late
frame is tracked at once, none is dropped), a mapper thread looping map_pending() as the node's
worker does, the node's thread counts. It reproduces the live gap between what background mapping
writes and the in-line run in seconds, without DDS, and logs every mapping run (the backlog it
found, its time) so that the cause can be read. As JSON per drive: ATE-dagger of the trajectory at
finish, keyframes, the backlog histogram, the tracker's time per frame and how late frames were.

  .venv/bin/python bench/live_replay.py --presets fast --seeds 1 2
  .venv/bin/python bench/live_replay.py --input D --param frontend.max_mapping_lag=1 --runs-log 12
"""
import argparse
import json
import sys
import threading
import time

import numpy as np

from mapping_lag import config_values, sources
from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.cpu_info import machine_summary
from sginit_ros.engine import build_vo, set_engine_threads
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.modes import NODE_LIVE, engine_summary, resolve_auto


def replay(cfg, frames, gt, rate: float, runs_log: int) -> dict:
    vo = build_vo(cfg, background_mapping=True, keep_retired_depth=False)
    runs, t0 = [], time.perf_counter()
    plan, optimize = vo.mapper.plan, vo.mapper.optimize

    def logged_plan(K):  # (under the state lock, as the mapper plans)
        waiting = len(vo.graph.pending)
        job = plan(K)
        if job is not None:
            runs.append({"t_s": round(time.perf_counter() - t0, 2), "frames_tracked": len(vo.graph.frames),
                         "backlog": waiting, "warmup": job.warmup, "window": len(job.ids)})
        return job

    def timed_optimize(job):
        start = time.perf_counter()
        result = optimize(job)
        runs[-1]["ms"] = round(1000 * (time.perf_counter() - start))
        return result

    vo.mapper.plan, vo.mapper.optimize = logged_plan, timed_optimize  # (reset() would replace the mapper)
    stop = threading.Event()

    def mapper():
        while not stop.is_set():
            if not vo.map_pending():
                time.sleep(0.002)

    thread = threading.Thread(target=mapper, name="live_replay_mapper")
    thread.start()
    track_ms, late_ms = [], []
    try:
        for n, frame in enumerate(frames):
            due = t0 + n / rate
            if time.perf_counter() < due:
                time.sleep(due - time.perf_counter())
            start = time.perf_counter()
            vo.track(frame)
            end = time.perf_counter()
            track_ms.append(1000 * (end - start))
            late_ms.append(1000 * (end - due))
    finally:
        stop.set()
        thread.join()
    traj = vo.finish()
    err = trajectory_errors(gt, traj.T_world_cam)
    return {"ate_sim3": round(err["ate_sim3"], 4), "ate_sim3_pct_of_path": round(100 * err["ate_sim3"] /
                                                                                 err["path_length_m"], 3),
            "keyframes": int(traj.is_keyframe.sum()), "mapping_runs": len(runs),
            "backlog_histogram": np.bincount([r["backlog"] for r in runs]).tolist() if runs else [],
            "track_ms_median": round(float(np.median(track_ms)), 1),
            "track_ms_p95": round(float(np.percentile(track_ms, 95)), 1),
            "late_ms_median": round(float(np.median(late_ms)), 1), "late_ms_p95": round(float(np.percentile(late_ms, 95)), 1),
            "frames_late_over_400ms": int(sum(v > 400 for v in late_ms)), "first_runs": runs[:runs_log]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--presets", nargs="+", default=["fast", "turns", "urban"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--input", nargs="+", default=[], metavar="DIR",
                    help="recorded drives with ground truth (e.g. `sginit synth --out DIR` folders) instead of "
                         "rendering --presets x --seeds in memory")
    ap.add_argument("--init", default="sginit", help="init mode (default sginit)")
    ap.add_argument("--rate", type=float, default=10.0, help="frames offered per second (default 10)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="a config value, e.g. frontend.max_mapping_lag=1 (repeatable)")
    ap.add_argument("--runs-log", type=int, default=6, metavar="N", help="mapping runs listed per drive (default 6)")
    args = ap.parse_args()
    if args.rate <= 0:
        ap.error("--rate must be positive")
    flat = config_values(ap, args)
    cfg = resolve_auto(from_flat(flat, base=SginitConfig()), NODE_LIVE)  # (vo_node's thread counts)
    set_engine_threads(cfg)
    sys.setswitchinterval(0.001)  # (as short a hand-over between the two threads as the node's)
    drives = []
    for label, src in sources(args):
        row = {"drive": label, **replay(cfg, list(src), src.gt_poses, args.rate, args.runs_log)}
        print(f"{label}: ATE-dagger {row['ate_sim3']} m, backlog histogram {row['backlog_histogram']}",
              file=sys.stderr, flush=True)
        drives.append(row)
    print(json.dumps({"machine": machine_summary(), "engine": engine_summary(cfg), "params": flat, "rate_hz": args.rate,
                      "drives": drives}, indent=1))


if __name__ == "__main__":
    main()
