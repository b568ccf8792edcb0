#!/usr/bin/env python3
"""Rendering speed of `sginit synth` (frames/s writing the KITTI layout), as JSON.

Median over --repeats runs; the single-process run is the baseline measured in
the same invocation.  Goal: >= 5 frames/s at 192x640 on 2 cores.
"""
import argparse
import json
import statistics
import tempfile
import time

from sginit_ros.cpu_info import machine_summary
from sginit_ros.data.kitti_writer import write_synthetic_kitti
from sginit_ros.geometry.camera import parse_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", default="urban")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="192x640")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    size = parse_size(args.size)
    result = {"preset": args.preset, "frames": args.frames, "size": args.size}
    for workers in (1, 2):
        fps = []
        for r in range(args.repeats):
            with tempfile.TemporaryDirectory() as d:
                t = time.perf_counter()
                write_synthetic_kitti(d, dict(preset=args.preset, frames=args.frames, seed=r, size=size),
                                      workers=workers)
                fps.append(args.frames / (time.perf_counter() - t))
        result[f"fps_workers{workers}"] = round(statistics.median(fps), 2)
        result[f"fps_workers{workers}_runs"] = [round(v, 2) for v in fps]
    result["speedup_vs_1_worker"] = round(result["fps_workers2"] / result["fps_workers1"], 2)
    result["goal_fps"] = 5.0
    result["machine"] = machine_summary()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
