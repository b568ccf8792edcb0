"""`sginit`: the batch tools. Each subcommand parses its flags here and calls
into the library; errors in the user's input end as one line and exit code 2."""
from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from pathlib import Path

from sginit_ros import __version__
from sginit_ros.config import ConfigError
from sginit_ros.data.frame import DataError
from sginit_ros.openmp import limit_spinning


@contextmanager
def _progress(total: int, desc: str):
    """A progress bar on stderr (only on a terminal); yields a per-frame callback."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, dynamic_ncols=True, disable=None)
    try:
        yield lambda _i: bar.update(1)
    finally:
        bar.close()


# `sginit run --global-ba PROFILE`: the frontend settings it stands for (full: the configured rounds,
# 3 by default, every edge measured afresh)
GLOBAL_BA_PROFILES = {
    "full": {"frontend.final_global_ba": True},
    "fast": {"frontend.final_global_ba": True, "frontend.global_ba_rounds": 1, "frontend.global_ba_reuse_px": 0.5},
}


def _size(text: str) -> tuple[int, int]:
    from sginit_ros.geometry.camera import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


# ---------------------------------------------------------------------- synth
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
    p.add_argument("--size", type=_size, default=(192, 640), help="HEIGHTxWIDTH")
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
    with _progress(args.frames, f"synth {args.preset}") as step:
        summary = write_synthetic_kitti(args.out, kwargs, sequence=args.sequence, force=args.force,
                                        workers=args.workers, progress=step)
    print(json.dumps(summary, indent=2))
    return 0


# ---------------------------------------------------------------------- kitti2bag
def _add_kitti2bag(sub):
    p = sub.add_parser("kitti2bag", help="convert a KITTI odometry folder to a rosbag2",
                       description="Write a rosbag2 (Jazzy, metadata version 9) with /camera/image_raw, "
                                   "/camera/camera_info and, when poses exist, /ground_truth/odom.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--root", required=True, type=Path, help="KITTI root (official tree or flat image_l/ layout)")
    p.add_argument("--sequence", default="00")
    p.add_argument("--camera", default="2", help="camera index (official layout) or l/r (flat layout)")
    p.add_argument("--out", required=True, type=Path, help="bag directory to create (must not exist)")
    p.add_argument("--storage", default="mcap", choices=["mcap", "sqlite3"])
    p.add_argument("--image-topic", default="/camera/image_raw")
    p.add_argument("--camera-info-topic", default="/camera/camera_info")
    p.add_argument("--gt-topic", default="/ground_truth/odom")
    p.add_argument("--camera-frame", default="camera_optical_frame", help="frame_id of images and camera_info")
    p.add_argument("--world-frame", default="world", help="frame_id of the ground-truth poses")
    p.set_defaults(func=_cmd_kitti2bag)


def _cmd_kitti2bag(args) -> int:
    from sginit_ros.data.bag_writer import BagTopics, write_frames_to_bag
    from sginit_ros.data.kitti import KittiOdometry

    camera = int(args.camera) if args.camera.isdigit() else args.camera
    source = KittiOdometry(args.root, args.sequence, camera)
    topics = BagTopics(args.image_topic, args.camera_info_topic, args.gt_topic, args.camera_frame,
                       args.world_frame)
    with _progress(len(source), "kitti2bag") as step:
        summary = write_frames_to_bag(source, args.out, args.storage, topics, progress=step)
    print(json.dumps(summary, indent=2))
    return 0


# ---------------------------------------------------------------------- run
def _add_run(sub):
    p = sub.add_parser("run", help="run the visual odometry on a KITTI folder or a rosbag2",
                       description="Run the VO over every frame; writes trajectory_tum.txt, trajectory_kitti.txt "
                                   "(every frame), config.yaml, keyframes.npz, trajectory.png, timing.json and, "
                                   "with ground truth, metrics.json.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--input", required=True, type=Path, help="KITTI root, rosbag2 directory or .mcap file")
    p.add_argument("--sequence", default="00")
    p.add_argument("--camera", default="2", help="KITTI camera index, or l/r for the flat layout")
    p.add_argument("--image-topic", default=None, help="image topic of a bag with several")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    from sginit_ros.config import INIT_MODES

    p.add_argument("--init", default=None, choices=list(INIT_MODES),
                   help="initialisation mode (config init.mode)")
    p.add_argument("--priors", default=None, help="priors checkpoint (sginit modes)")
    p.add_argument("--size", type=_size, default=None, help="working HEIGHTxWIDTH (config frontend.image_*)")
    p.add_argument("--adapt-priors", type=int, default=0, metavar="STEPS",
                   help="first fine-tune the priors self-supervised on this recording for STEPS steps (writes "
                        "OUT/adapted_priors.pt and its CSV log; priors modes only)")
    p.add_argument("--global-ba", nargs="?", const="full", default=None, choices=sorted(GLOBAL_BA_PROFILES),
                   help="finish with a global BA over a denser keyframe graph (frontend.final_global_ba): lower ATE. "
                        "full (the default): frontend.global_ba_rounds rounds (3), every edge measured afresh, "
                        "about 0.55x the frames/s end to end on kitti_seq_a; fast: 1 round that keeps the window's flow where the "
                        "estimate has barely moved, 0.84x there (median 11.4 frames/s; docs/RESULTS.md)")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration (params.yaml form or bare tree)")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty output folder")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args) -> int:
    from sginit_ros.config import SginitConfig, from_flat, load_yaml
    from sginit_ros.pipeline import open_source, run_pipeline

    cfg = load_yaml(args.config) if args.config else SginitConfig()
    overrides = {}
    if args.init:
        overrides["init.mode"] = args.init
    if args.priors:
        overrides["init.priors_path"] = args.priors
    if args.size:
        overrides["frontend.image_height"], overrides["frontend.image_width"] = args.size
    if args.global_ba:
        overrides.update(GLOBAL_BA_PROFILES[args.global_ba])
    cfg = from_flat(overrides, base=cfg)
    source = open_source(args.input, args.sequence, args.camera, args.image_topic)
    with _progress(len(source), "sginit run") as step:
        summary = run_pipeline(source, args.out, cfg, force=args.force, progress=step, adapt_steps=args.adapt_priors,
                               log=lambda m: print(m, file=sys.stderr))
    print(json.dumps(summary, indent=2))
    return 0


# ---------------------------------------------------------------------- eval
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


# ---------------------------------------------------------------------- demo
def _add_demo(sub):
    p = sub.add_parser("demo", help="the end-to-end demo on an embedded synthetic drive",
                       description="Render a held-out synthetic drive that starts with a sharp turn, convert "
                                   "it to a rosbag2, read it back, check the ground truth photometrically, run "
                                   "the VO with the default initialisation and (with the shipped demo priors) "
                                   "SG-Init and depth_only, and write the ATE table, trajectories.png, depth.png, TUM files and "
                                   "a bag of each run's outputs. Needs no arguments.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("demo_output"),
                   help="parent folder; each run writes a new timestamped folder inside it")
    p.add_argument("--frames", type=int, default=60)
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args) -> int:
    from sginit_ros.demo import run_demo

    summary = run_demo(args.out, frames=args.frames, progress_factory=_progress)
    print(json.dumps(summary, indent=2))
    return 0


# --------------------------------------------------------------------- bench
def _add_bench(sub):
    from sginit_ros.ablation import SUITES
    from sginit_ros.config import INIT_MODES

    p = sub.add_parser("bench", help="the ablation: every init mode on held-out drives (paper Tables I, IV, V)",
                       description="Run each init mode of a suite on held-out synthetic drives (seeds 1-3; the "
                                   "demo priors train on 100/101) and, in the paper suite, kitti_seq_a. Prints "
                                   "JSON (per run and per preset); writes rows.json and table.md to --out. "
                                   "Suites: " + "; ".join(f"{k}: {'/'.join(v.presets)}, seeds {'/'.join(map(str, v.seeds))}, "
                                                         f"{v.frames} frames, modes {'/'.join(v.modes)}"
                                                         for k, v in SUITES.items()) + ".",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--suite", choices=sorted(SUITES), default="quick")
    p.add_argument("--priors", nargs="*", default=[], metavar="LABEL=CKPT",
                   help="checkpoints to compare, e.g. guided=a.pt unguided=b.pt (a bare path is labelled 'priors')")
    p.add_argument("--modes", nargs="+", default=None, choices=INIT_MODES, metavar="MODE",
                   help="run only these init modes (default: the suite's); one of " + ", ".join(INIT_MODES))
    p.add_argument("--kitti", type=Path, default=None, help="kitti_seq_a folder (default: ../shared/data/kitti_seq_a)")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration for every run")
    p.add_argument("--out", type=Path, default=None, help="folder for rows.json and table.md (must not exist)")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args) -> int:
    from sginit_ros import ablation
    from sginit_ros.config import SginitConfig, load_yaml

    if args.out is not None and args.out.exists():
        raise DataError(f"{args.out} exists; choose a new folder")
    priors = {}
    for item in args.priors:
        label, _, path = item.rpartition("=")
        priors[label or "priors"] = path
    cfg = load_yaml(args.config) if args.config else SginitConfig()
    if args.kitti is not None:
        ablation.KITTI_SEQ_A = args.kitti
    def save(rows):  # after every run: an interrupted suite keeps its rows
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "rows.json").write_text(json.dumps(rows, indent=2))
            (args.out / "table.md").write_text(ablation.markdown_table(ablation.summarise(rows)))

    suite = ablation.with_modes(ablation.SUITES[args.suite], args.modes)
    rows = ablation.run_suite(suite, priors, cfg, progress=lambda m: print(m, file=sys.stderr),
                              on_row=save)
    summary = ablation.summarise(rows)
    print(json.dumps({"suite": args.suite, "modes": list(suite.modes), "priors": priors, "summary": summary, "runs": rows}, indent=2))
    return 0


# ---------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sginit", description="SG-Init monocular visual odometry: batch tools (data, conversion, VO runs, evaluation, demo).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_synth(sub)
    _add_kitti2bag(sub)
    _add_run(sub)
    _add_eval(sub)
    _add_demo(sub)
    _add_bench(sub)
    from sginit_ros.priors_cli import add_priors_commands

    add_priors_commands(sub, _size)
    return parser


ENGINE_COMMANDS = ("run", "demo", "bench")  # where the OpenMP spin setting was measured


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ENGINE_COMMANDS:
        limit_spinning()
    try:
        return args.func(args)
    except (DataError, ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"sginit {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sginit {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
