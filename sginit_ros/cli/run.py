"""`sginit run`, `sginit demo` and `sginit bench`: the engine on a recording, on the embedded
demo drive, and on the ablation suites."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sginit_ros.cli.common import (INPUT_KINDS, add_input_arguments, add_output_arguments, open_input, output_folder,
                                   progress, size_type)


def add_commands(sub) -> None:
    _add_run(sub)
    _add_demo(sub)
    _add_bench(sub)


def _add_run(sub):
    from sginit_ros.config import GLOBAL_BA_PROFILES
    from sginit_ros.modes import MODE_NAMES

    p = sub.add_parser("run", help="run the visual odometry on a recording",
                       description="Run the VO over every frame; writes trajectory_tum.txt, trajectory_kitti.txt "
                                   "(every frame), config.yaml (the resolved configuration), keyframes.npz, "
                                   "trajectory.png, timing.json and, with ground truth, metrics.json.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_input_arguments(p, INPUT_KINDS)
    add_output_arguments(p, "results", "run")
    p.add_argument("--init", default=None, choices=list(MODE_NAMES), help="initialisation mode (config init.mode)")
    p.add_argument("--priors", default=None, help="priors checkpoint (priors modes; default: the shipped one)")
    p.add_argument("--size", type=size_type, default=None, help="working HEIGHTxWIDTH (config frontend.image_*)")
    p.add_argument("--crop", type=float, default=None, metavar="Y",
                   help="crop inputs of another aspect ratio to the working one, rows centred at this fraction of the "
                        "height (config frontend.crop_center_y; the priors' training crop)")
    p.add_argument("--adapt-priors", type=int, default=0, metavar="STEPS",
                   help="first fine-tune the priors self-supervised on this recording for STEPS steps (writes "
                        "OUT/adapted_priors.pt and its CSV log; priors modes only)")
    p.add_argument("--global-ba", nargs="?", const="full", default=None, choices=sorted(GLOBAL_BA_PROFILES),
                   help="how the run finishes: with a global BA over a denser keyframe graph (lower ATE), fast (the "
                        "default: one round that keeps the window's flow where the estimate barely moved) or full "
                        "(--global-ba alone: frontend.global_ba_rounds rounds, every edge measured afresh); none: the "
                        "sliding window's result. A --config with frontend.final_global_ba: true keeps its own")
    p.add_argument("--no-global-ba", dest="global_ba", action="store_const", const="none",
                   help="the same as --global-ba none")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration (params.yaml form or bare tree)")
    p.add_argument("--camera-height", type=float, default=None, metavar="M",
                   help="the camera's height above the road in metres (KITTI: 1.65): metric trajectories and depth "
                        "(config scale.camera_height_m)")
    p.add_argument("--view", action="store_true",
                   help="serve a live view for Foxglove while it runs (ws://foxglove.host:foxglove.port, "
                        "127.0.0.1:8765 by default)")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args) -> int:
    from sginit_ros.config import SginitConfig, from_flat, load_yaml, with_global_ba
    from sginit_ros.pipeline import run_pipeline

    cfg = load_yaml(args.config) if args.config else SginitConfig()
    overrides = {}
    if args.init:
        overrides["init.mode"] = args.init
    if args.priors:
        overrides["init.priors_path"] = args.priors
    if args.size:
        overrides["frontend.image_height"], overrides["frontend.image_width"] = args.size
    if args.crop is not None:
        overrides["frontend.crop_center_y"] = args.crop
    if args.camera_height is not None:
        overrides["scale.camera_height_m"] = args.camera_height
    cfg = with_global_ba(from_flat(overrides, base=cfg), args.global_ba)
    source = open_input(args)
    view = None
    if args.view:
        from sginit_ros.viewer import FoxgloveView

        view = FoxgloveView(cfg.foxglove.host, cfg.foxglove.port, cfg.frames.odom_frame)
        print(f"Foxglove view on ws://{cfg.foxglove.host}:{view.port}", file=sys.stderr)
    try:
        with progress(len(source), "sginit run") as step:
            summary = run_pipeline(source, output_folder(args, "run"), cfg, progress=step,
                                   adapt_steps=args.adapt_priors, log=lambda m: print(m, file=sys.stderr), view=view)
    finally:
        if view is not None:
            view.close()
    print(json.dumps(summary, indent=2))
    return 0


def _add_demo(sub):
    p = sub.add_parser("demo", help="the end-to-end demo on an embedded synthetic drive",
                       description="Render a held-out synthetic drive that starts with a sharp turn, convert "
                                   "it to a rosbag2, read it back, check the ground truth photometrically, run "
                                   "the VO with the default initialisation and (with the shipped demo priors) "
                                   "SG-Init and depth_only, and write the ATE table, trajectories.png, depth.png, TUM "
                                   "files and a bag of each run's outputs. Needs no arguments.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_output_arguments(p, "demo_output", "demo")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--json", action="store_true", help="print the whole summary as JSON instead of the report")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args) -> int:
    from sginit_ros.demo import report, run_demo

    summary = run_demo(output_folder(args, "demo")(), frames=args.frames, progress_factory=progress)
    print(json.dumps(summary, indent=2) if args.json else report(summary))
    return 0


def _add_bench(sub):
    from sginit_ros.ablation import SUITES
    from sginit_ros.modes import MODE_NAMES

    p = sub.add_parser("bench", help="the ablation: every init mode on held-out drives (paper Tables I, IV, V)",
                       description="Run each init mode of a suite on held-out synthetic drives (seeds 1-3; the "
                                   "demo priors train on 100/101) and, in the paper suite, kitti_seq_a. Prints "
                                   "JSON (per run and per preset); writes rows.json and table.md to the output "
                                   "folder. Suites: " + "; ".join(
                                       f"{k}: {'/'.join(v.presets)}, seeds {'/'.join(map(str, v.seeds))}, "
                                       f"{v.frames} frames, modes {'/'.join(v.modes)}" for k, v in SUITES.items()) + ".",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--suite", choices=sorted(SUITES), default="quick")
    p.add_argument("--priors", nargs="*", default=[], metavar="LABEL=CKPT",
                   help="checkpoints to compare, e.g. guided=a.pt unguided=b.pt (a bare path is labelled 'priors'; "
                        "none: the shipped one, labelled 'shipped')")
    p.add_argument("--modes", nargs="+", default=None, choices=MODE_NAMES, metavar="MODE",
                   help="run only these init modes (default: the suite's); one of " + ", ".join(MODE_NAMES))
    p.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                   help="the drives' seeds instead of the suite's (e.g. a block never used to choose a setting)")
    p.add_argument("--kitti", type=Path, default=None, help="kitti_seq_a folder (default: ../shared/data/kitti_seq_a)")
    p.add_argument("--config", type=Path, default=None, help="YAML configuration for every run")
    add_output_arguments(p, "results", "bench")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args) -> int:
    from sginit_ros import ablation
    from sginit_ros.config import SginitConfig, load_yaml

    priors = {}
    for item in args.priors:
        label, _, path = item.rpartition("=")
        priors[label or "priors"] = path
    cfg = load_yaml(args.config) if args.config else SginitConfig()
    suite = ablation.with_seeds(ablation.with_modes(ablation.SUITES[args.suite], args.modes), args.seeds)
    out = output_folder(args, "bench")()

    def save(rows):  # after every run: an interrupted suite keeps its rows
        (out / "rows.json").write_text(json.dumps(rows, indent=2))
        (out / "table.md").write_text(ablation.markdown_table(ablation.summarise(rows)))

    rows = ablation.run_suite(suite, priors, cfg, progress=lambda m: print(m, file=sys.stderr), on_row=save,
                              kitti=args.kitti)
    summary = ablation.summarise(rows)
    from sginit_ros.cpu_info import machine_summary
    from sginit_ros.modes import engine_summaries

    print(json.dumps({"machine": machine_summary(), "engines": engine_summaries(cfg, suite.modes),
                      "suite": args.suite, "modes": list(suite.modes), "seeds": list(suite.seeds), "priors": priors,
                      "output": str(out),
                      "summary": summary, "runs": rows}, indent=2))
    return 0


