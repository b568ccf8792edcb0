#!/usr/bin/env python3
"""The pipeline's work, and the frames/s it allows: one init mode on one rendered drive, run as
`sginit run` runs it, once with every pool of the engine at one thread (torch, OpenCV, the
update operator's DIS), whose wall time is then its work in CPU seconds, and once at --threads;
the two are alternated --rounds times in one process. Prints JSON: each setting's frames/s and
CPU time, and the bound the work sets at --threads cores, frames / (work / threads), which no
scheduling of the same work can beat. Goal: >= 15 frames/s for the full SG-Init
pipeline at 192x640, priors included.

  .venv/bin/python bench/pipeline_work.py --preset fast --seed 1
  .venv/bin/python bench/pipeline_work.py --preset urban --seed 2 --mode default
"""
import argparse
import json
import resource
import statistics
import time
from pathlib import Path
from dataclasses import replace

from sginit_ros.openmp import limit_spinning

limit_spinning()  # as `sginit run` runs: before torch loads

import cv2  # noqa: E402
import torch  # noqa: E402

from sginit_ros.ablation import PRESETS, _Frames, _run_one  # noqa: E402
from sginit_ros.config import SginitConfig, load_yaml  # noqa: E402
from sginit_ros.cpu_info import machine_summary  # noqa: E402
from sginit_ros.data.synthetic import SyntheticSource  # noqa: E402
from sginit_ros.priors.shipped import DEMO_PRIORS  # noqa: E402
from sginit_ros.modes import INIT_MODES, MODE_NAMES, engine_summary, resolve_auto  # noqa: E402
from sginit_ros.priors.api import Priors  # noqa: E402


def _cpu_s() -> float:
    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def _timed_run(drive, cfg, priors, threads: int) -> dict:
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    cfg = replace(cfg, frontend=replace(cfg.frontend, flow_threads=threads))
    cpu, wall = _cpu_s(), time.perf_counter()
    row = _run_one(drive, cfg, priors)
    return {"wall_s": time.perf_counter() - wall, "cpu_s": _cpu_s() - cpu, "fps": row["fps"],
            "ate_sim3_pct": row["ate_sim3_pct"]}


def _config(path, args) -> SginitConfig:
    cfg = load_yaml(path) if path else SginitConfig()
    cfg = replace(cfg, init=replace(cfg.init, mode=args.mode),
                  frontend=replace(cfg.frontend, image_height=args.size[0], image_width=args.size[1])).validate()
    return resolve_auto(cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="fast", choices=sorted(PRESETS))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", type=int, nargs=2, default=(192, 640), metavar=("H", "W"))
    ap.add_argument("--mode", default="sginit", choices=MODE_NAMES)
    ap.add_argument("--priors", default=str(DEMO_PRIORS), help="checkpoint (default: the shipped demo priors)")
    ap.add_argument("--threads", type=int, default=2, help="the cores to bound for (default 2)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--config", type=Path, default=None, help="YAML configuration (as `sginit run --config`)")
    ap.add_argument("--against", type=Path, default=None,
                    help="a second YAML configuration whose one-thread work is measured in the same process, "
                         "alternated with the first: prints its work and the ratio")
    args = ap.parse_args()
    if args.threads < 2 or args.rounds < 1 or args.frames < 10:
        ap.error("--threads >= 2, --rounds >= 1 and --frames >= 10")
    cfg = _config(args.config, args)
    other = _config(args.against, args) if args.against else None
    priors = {}  # per thread count: ONNX Runtime and OpenVINO fix theirs when the networks are built
    for threads in (1, args.threads):
        torch.set_num_threads(threads)
        priors[threads] = Priors.from_file(args.priors, cfg.device, cfg.init.priors_precision,
                                           cfg.init.priors_runtime) if INIT_MODES[args.mode].needs_priors else None
    other_priors = priors[1]
    if other is not None and (other.init.priors_precision, other.init.priors_runtime) != (
            cfg.init.priors_precision, cfg.init.priors_runtime) and priors[1] is not None:
        torch.set_num_threads(1)  # (the second configuration's own networks: int8, another runtime)
        other_priors = Priors.from_file(args.priors, other.device, other.init.priors_precision,
                                        other.init.priors_runtime)
    src = SyntheticSource(args.preset, frames=args.frames, seed=args.seed, size=tuple(args.size))
    drive = _Frames(f"{args.preset}/{args.seed}", list(src), src.gt_poses)
    _timed_run(drive, cfg, priors[args.threads], args.threads)  # (warm-up: first calls allocate and pick kernels)
    runs = {1: [], args.threads: []}
    against = []
    for r in range(args.rounds):
        for threads in ((1, args.threads) if r % 2 == 0 else (args.threads, 1)):
            runs[threads].append(_timed_run(drive, cfg, priors[threads], threads))
        if other is not None:
            against.append(_timed_run(drive, other, other_priors, 1))
    work = statistics.median(run["wall_s"] for run in runs[1])
    out = {"preset": args.preset, "seed": args.seed, "frames": args.frames, "size": list(args.size),
           "mode": args.mode, "rounds": args.rounds,
           "work_cpu_s": round(work, 2),
           # (at one thread CPU time equals wall time: a check that nothing else ran meanwhile)
           "one_thread_cpu_over_wall": round(statistics.median(run["cpu_s"] / run["wall_s"] for run in runs[1]), 3),
           f"fps_bound_{args.threads}_cores": round(args.frames / (work / args.threads), 2)}
    for threads, rows in runs.items():
        out[f"fps_{threads}_threads"] = round(statistics.median(row["fps"] for row in rows), 2)
        out[f"fps_{threads}_threads_runs"] = [row["fps"] for row in rows]
        out[f"cpu_s_{threads}_threads"] = round(statistics.median(row["cpu_s"] for row in rows), 2)
    out[f"share_of_bound_{args.threads}_threads"] = round(
        out[f"fps_{args.threads}_threads"] / out[f"fps_bound_{args.threads}_cores"], 3)
    # the thread count changes no number
    out["ate_sim3_pct"] = sorted({row["ate_sim3_pct"] for rows in runs.values() for row in rows})
    if other is not None:
        other_work = statistics.median(run["wall_s"] for run in against)
        out["against"] = {"config": str(args.against), "work_cpu_s": round(other_work, 2),
                          "work_cpu_s_runs": [round(run["wall_s"], 2) for run in against],
                          "work_ratio_against_over_config": round(other_work / work, 3),
                          "priors_precision": other.init.priors_precision,
                          "priors_runtime": None if other_priors is None else other_priors.runtime,
                          "ate_sim3_pct": sorted({run["ate_sim3_pct"] for run in against})}
    out["config"] = None if args.config is None else str(args.config)
    out["machine"] = machine_summary()
    out["priors"] = None if priors[1] is None else {"checkpoint": args.priors, "precision": cfg.init.priors_precision,
                                                    "runtime": priors[1].runtime}  # (as run)
    out["engine"] = {**engine_summary(cfg), "thread_counts_timed": [1, args.threads]}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
