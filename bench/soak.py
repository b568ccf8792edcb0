#!/usr/bin/env python3
"""vo_node soak: a long stream offered faster than the camera rate, as JSON: the queue stays
bounded and its drops are counted, resident memory (RSS) grows by at most --max-growth-mb from
frame 1,000 to the end, and the latency stays flat (median per 1,000 Odometry messages).

A drive of --drive-frames frames is rendered once and played forwards and backwards (the camera
stops and reverses at each end) for --frames frames, so the input takes fixed memory and the
growth is the node's. Streamed over DDS from this process at --rate Hz (2x a 10 Hz camera).

  .venv/bin/python bench/soak.py --frames 10000 --rate 20
"""
import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from engine_memory import ping_pong  # noqa: E402  (this folder's scripts)
from ros_latency import node_engine, run_rate  # noqa: E402

from sginit_ros.cpu_info import machine_summary  # noqa: E402
from sginit_ros.data.synthetic import SyntheticSource  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--rate", type=float, default=20.0, help="frames offered per second (the camera's 10 Hz x 2)")
    ap.add_argument("--drive-frames", type=int, default=300)
    ap.add_argument("--preset", default="urban")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--size", default="192x640")
    ap.add_argument("--domain", default="92")
    ap.add_argument("--max-growth-mb", type=float, default=30.0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE")
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    src = SyntheticSource(args.preset, frames=args.drive_frames, seed=args.seed, size=(h, w))
    images = [src[i].image for i in range(len(src))]
    frames = [images[i] for i in ping_pong(len(images), args.frames)]  # (references: no extra memory)
    run = run_rate(frames, None, src.K, args.rate, args.frames, args.size, args.domain, args.param)
    rss = run["vo_node_rss_mb"]
    start = min((k for k in rss if k >= 1000), default=None)
    growth = round(rss[max(rss)] - rss[start], 1) if start is not None else None
    print(json.dumps({"machine": machine_summary(), "engine": node_engine(h, w, args.param),
                      "drive": f"{args.preset} seed {args.seed}, ping-pong",
                      "rss_growth_mb_from_1000": growth, "max_growth_mb": args.max_growth_mb,
                      "memory_bound_met": growth is not None and growth <= args.max_growth_mb, **run}, indent=2))


if __name__ == "__main__":
    main()
