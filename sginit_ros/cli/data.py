"""`sginit synth`, `sginit to-bag` (alias kitti2bag) and `sginit eval`: making, converting and
scoring recordings."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from sginit_ros.cli.common import INPUT_KINDS, add_input_arguments, open_input, progress, size_type
from sginit_ros.data.frame import DataError


def add_commands(sub) -> None:
    _add_synth(sub)
    _add_to_bag(sub)
    _add_eval(sub)


def _add_synth(sub):
    from sginit_ros.data.synth.presets import PRESETS

    p = sub.add_parser("synth", help="render a synthetic drive in the KITTI odometry layout",
                       description="Render a synthetic driving sequence with ground-truth poses, depth "
                                   "(KITTI depth PNG) and moving-object masks, in the official KITTI "
                                   "odometry layout (sequences/XX/image_2, calib.txt, times.txt, poses/XX.txt).",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", required=True, type=Path, help="dataset root to write")
    p.add_argument("--preset", default="urban", choices=sorted(PRESETS),
                   help="; ".join(f"{k}: {v.description}" for k, v in PRESETS.items()))
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=size_type, default=(192, 640), help="HEIGHTxWIDTH")
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--sequence", default="00", help="KITTI sequence name")
    p.add_argument("--supersample", type=int, default=2, help="anti-aliasing samples per pixel and axis")
    p.add_argument("--noise", type=float, default=None, help="sensor noise sigma in grey levels (preset default)")
    p.add_argument("--exposure-change", type=float, default=None,
                   help="relative amplitude of exposure drift (preset default)")
    p.add_argument("--workers", type=int, default=2, help="rendering processes")
    p.add_argument("--force", action="store_true", help="overwrite an existing sequence")
    p.set_defaults(func=_cmd_synth)


def _cmd_synth(args) -> int:
    from sginit_ros.data.kitti_writer import write_synthetic_kitti

    if args.frames < 1:
        raise DataError("--frames must be >= 1")
    kwargs = dict(preset=args.preset, frames=args.frames, seed=args.seed, size=args.size, fps=args.fps,
                  supersample=args.supersample, noise_sigma=args.noise, exposure_change=args.exposure_change)
    with progress(args.frames, f"synth {args.preset}") as step:
        summary = write_synthetic_kitti(args.out, kwargs, sequence=args.sequence, force=args.force,
                                        workers=args.workers, progress=step)
    print(json.dumps(summary, indent=2))
    return 0


def _add_to_bag(sub):
    p = sub.add_parser("to-bag", aliases=["kitti2bag"], help="convert a recording (KITTI, frames, video) to a rosbag2",
                       description="Write a rosbag2 (Jazzy, metadata version 9) with /camera/image_raw, "
                                   "/camera/camera_info and, when the input has poses, /ground_truth/odom.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_input_arguments(p, INPUT_KINDS, bag_topic=False, names=("--input", "--root"))
    p.add_argument("--out", required=True, type=Path, help="bag directory to create (must not exist)")
    p.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    p.add_argument("--image-topic", dest="topic_image", default="/camera/image_raw", help="image topic to write")
    p.add_argument("--camera-info-topic", default="/camera/camera_info")
    p.add_argument("--gt-topic", default="/ground_truth/odom")
    p.add_argument("--camera-frame", default="camera_optical_frame", help="frame_id of images and camera_info")
    p.add_argument("--world-frame", default="world", help="frame_id of the ground-truth poses")
    p.set_defaults(func=_cmd_to_bag)


def _cmd_to_bag(args) -> int:
    from sginit_ros.data.bag_writer import BagTopics, write_frames_to_bag

    source = open_input(args)
    topics = BagTopics(args.topic_image, args.camera_info_topic, args.gt_topic, args.camera_frame, args.world_frame)
    with progress(len(source), "to-bag") as step:
        summary = write_frames_to_bag(source, args.out, args.storage, topics, progress=step)
    print(json.dumps(summary, indent=2))
    return 0


def _add_eval(sub):
    p = sub.add_parser("eval", help="trajectory error of an estimate against ground truth (evo)",
                       description="Print JSON: ate (scale-only alignment, the paper's ATE), ate_sim3 (Sim(3) "
                                   "Umeyama, ATE-dagger), ate_se3, rpe_10m; RMSE in metres.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--gt", required=True, type=Path)
    p.add_argument("--est", required=True, type=Path)
    p.add_argument("--format", default="kitti", choices=["kitti", "tum"])
    p.add_argument("--max-diff", type=float, default=0.01, help="TUM stamp association tolerance, seconds")
    p.set_defaults(func=_cmd_eval)


def _cmd_eval(args) -> int:
    from sginit_ros.eval.trajectory_metrics import evaluate_files

    print(json.dumps(evaluate_files(args.gt, args.est, args.format, args.max_diff), indent=2))
    return 0
