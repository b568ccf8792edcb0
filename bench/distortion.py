#!/usr/bin/env python3
"""Lens distortion end to end, as JSON: synthetic drives seen by a pinhole camera and by the
same camera with distortion (camera_info D, through a rosbag2 as a user records one).
Per drive and as medians: ATE-dagger of the pinhole drive, of the distorted bag (the reader
undistorts it), and of the distorted images with D ignored (what the engine did before).
Both cameras' images come from one render at twice the size (data/synth/distortion.py).

  .venv/bin/python bench/distortion.py --preset urban --seeds 1 2 3 4 5 --frames 100
"""
import argparse
import json
import statistics
import tempfile
from pathlib import Path

from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.cpu_info import machine_summary
from sginit_ros.data.bag import BagSource
from sginit_ros.data.bag_writer import BagTopics, write_frames_to_bag
from sginit_ros.data.synth.distortion import KITTI_LIKE, drive_pair
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.pipeline import run_vo

def ate_dagger(source, cfg) -> float:
    _, traj, _, _ = run_vo(source, cfg)
    return round(trajectory_errors(source.gt_poses, traj.T_world_cam)["ate_sim3"], 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="urban")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", default="192x640")
    ap.add_argument("--init", default="default", help="init mode (the shipped priors for priors modes)")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    model, D = KITTI_LIKE
    cfg = from_flat({"frontend.image_height": size[0], "frontend.image_width": size[1], "init.mode": args.init,
                     "init.priors_path": str(Path(__file__).parents[1] / "sginit_ros/models/demo_priors.pt")},
                    base=SginitConfig())
    rows = []
    for seed in args.seeds:
        pinhole, distorted = drive_pair(args.preset, seed, args.frames, size, model, D)
        with tempfile.TemporaryDirectory() as tmp:
            write_frames_to_bag(distorted, Path(tmp) / "bag", topics=BagTopics(distortion_model=model, d=D))
            with BagSource(Path(tmp) / "bag") as bag:
                undistorted = ate_dagger(bag, cfg)
        rows.append({"seed": seed, "pinhole": ate_dagger(pinhole, cfg), "distorted_bag": undistorted,
                     "distortion_ignored": ate_dagger(distorted, cfg)})
        print(json.dumps(rows[-1]), flush=True)
    med = {k: statistics.median(r[k] for r in rows) for k in ("pinhole", "distorted_bag", "distortion_ignored")}
    print(json.dumps({"machine": machine_summary(), "preset": args.preset, "size": args.size,
                      "frames": args.frames, "init": args.init, "distortion": {"model": model, "D": D},
                      "ate_sim3_m_median": med, "ratio_bag_to_pinhole": round(med["distorted_bag"] / med["pinhole"], 3),
                      "runs": rows}, indent=2))


if __name__ == "__main__":
    main()
