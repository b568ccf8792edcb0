"""`sginit train`, `eval-depth`, `depth-png`, `zero-shot-sim` and `import-priors`: the priors' commands."""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from sginit_ros.cli.common import add_input_arguments, intrinsics_type, open_input, size_type
from sginit_ros.data.frame import DataError


def _check_crop(crop: float) -> None:
    """--crop as train and depth-png take it (the priors' crop; -1: none)."""
    if not (crop == -1 or 0 <= crop <= 1):  # also rejects NaN
        raise DataError(f"--crop must be in [0, 1] or -1, got {crop}")


def _add_train(sub):
    p = sub.add_parser("train", help="train DepthNet + PoseNet self-supervised on video",
                       description="Self-supervised training on triplets (t-1, t, t+1): 0.85*(1-SSIM)/2 + 0.15*L1 "
                                   "photometric loss with per-pixel minimum reprojection and auto-masking, edge-aware "
                                   "smoothness, four scales, colour jitter; optional zero-shot guidance (normal and "
                                   "ranking losses against pseudo-depth). Writes CKPT each epoch, CKPT.resume.pt "
                                   "(with optimizer state) and a CSV log beside it. Run under `torchrun "
                                   "--nproc_per_node N -m sginit_ros.cli train ...` for DDP.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--input", required=True, nargs="+",
                   help="recordings: bags, KITTI, RGB-D or frame folders, videos (with --intrinsics), or "
                        "synth:PRESET:SEED[:FRAMES] (rendered on the fly)")
    p.add_argument("--out", required=True, help="checkpoint file to write")
    p.add_argument("--intrinsics", type=intrinsics_type, default=None, metavar="FX,FY,CX,CY",
                   help="camera intrinsics of inputs without their own (videos, frame folders without K.txt)")
    p.add_argument("--size", type=size_type, default=(192, 640), help="training HEIGHTxWIDTH (multiples of 32)")
    p.add_argument("--crop", type=float, default=-1.0, metavar="Y",
                   help="crop inputs of another aspect ratio to the training size's, rows centred at this fraction "
                        "of the height (run the engine with the same --crop); -1: resize as they are")
    p.add_argument("--epochs", type=int, default=20)
    p.add_argument("--max-steps", type=int, default=0, help="stop after this many steps (0 = no limit)")
    p.add_argument("--batch", type=int, default=4, help="triplets per step and process")
    p.add_argument("--lr-step-epochs", type=int, default=15, help="lr x0.1 after every this many epochs")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--zero-shot", nargs="+", default=["none"],
                   help="pseudo-depth folder per input (one file per frame; none for an input without), or none")
    p.add_argument("--zero-shot-kind", default="auto", choices=["auto", "depth", "disparity"],
                   help="what the pseudo-depth files hold (auto: disparity for `sginit zero-shot-sim` folders, else depth)")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.add_argument("--resume", default=None, help="checkpoint or .resume.pt to continue from")
    p.add_argument("--init-from", default=None,
                   help="start from this checkpoint's weights with a new schedule and optimizer (fine-tuning)")
    p.add_argument("--freeze-depth", action="store_true",
                   help="train the PoseNet only, against the (trained) DepthNet of --init-from")
    p.add_argument("--new-pose", action="store_true", help="with --init-from: start the PoseNet from fresh weights")
    p.add_argument("--imagenet", default=None, help="torchvision resnet18 state-dict file to start the encoders from")
    p.add_argument("--min-depth", type=float, default=0.1)
    p.add_argument("--max-depth", type=float, default=100.0)
    p.add_argument("--smoothness", type=float, default=1e-4)
    p.add_argument("--translation-scale", type=float, default=1.0,
                   help="PoseNet translation output gain (Monodepth2's 0.01 needs a far longer schedule)")
    p.add_argument("--rotation-scale", type=float, default=0.01, help="PoseNet rotation output gain")
    p.add_argument("--normal-weight", type=float, default=0.1, help="zero-shot normal loss weight")
    p.add_argument("--rank-weight", type=float, default=0.1, help="zero-shot ranking loss weight")
    p.add_argument("--si-weight", type=float, default=0.0,
                   help="zero-shot scale-invariant log loss weight (beyond SC-Depth V3; 0 = off)")
    p.add_argument("--rotation-weight", type=float, default=0.0,
                   help="PoseNet rotation loss against the two-view (essential-matrix) rotation of DIS flow between "
                        "the training frames: label-free, and what teaches PoseNet to turn on a short schedule "
                        "(0 = off)")
    p.add_argument("--no-jitter", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--half", action="store_true", help="store the final weights in fp16 (half the size)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads per process (0 = default)")
    p.add_argument("--force", action="store_true", help="overwrite an existing checkpoint")
    p.set_defaults(func=_cmd_train)


def _cmd_train(args) -> int:
    from sginit_ros.training.trainer import TrainConfig, train

    if (args.freeze_depth or args.new_pose) and not args.init_from:
        raise DataError("--freeze-depth and --new-pose need --init-from CHECKPOINT (the DepthNet to keep)")
    if args.size[0] % 32 or args.size[1] % 32:
        raise DataError(f"--size {args.size[0]}x{args.size[1]}: both sides must be multiples of 32")
    zero_shot = [] if args.zero_shot == ["none"] else args.zero_shot
    K = args.intrinsics  # (plain floats: the checkpoint stores the config as data)
    intrinsics = None if K is None else [float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])]
    _check_crop(args.crop)
    cfg = TrainConfig(inputs=args.input, out=args.out, intrinsics=intrinsics, crop_center_y=args.crop,
                      size=args.size, epochs=args.epochs,
                      max_steps=args.max_steps,
                      batch=args.batch, lr=args.lr, lr_step_epochs=args.lr_step_epochs, zero_shot=zero_shot,
                      zero_shot_kind=args.zero_shot_kind,
                      device=args.device, resume=args.resume, imagenet=args.imagenet, min_depth=args.min_depth,
                      max_depth=args.max_depth, smoothness=args.smoothness, jitter=not args.no_jitter,
                      translation_scale=args.translation_scale, rotation_scale=args.rotation_scale,
                      init_from=args.init_from, freeze_depth=args.freeze_depth, new_pose=args.new_pose,
                      normal_weight=args.normal_weight,
                      rank_weight=args.rank_weight, si_weight=args.si_weight, rotation_weight=args.rotation_weight,
                      seed=args.seed, half=args.half, threads=args.threads, force=args.force)
    summary = train(cfg, log=lambda m: print(m, file=sys.stderr))
    if int(os.environ.get("RANK", 0)) == 0:
        print(json.dumps(summary, indent=2))
    return 0


def _add_eval_depth(sub):
    p = sub.add_parser("eval-depth", help="depth (and pose) metrics of a priors checkpoint against ground truth",
                       description="Print JSON: abs_rel, sq_rel, rmse, delta1 (median scaling per image, 80 m cap) "
                                   "over frames with ground-truth depth (sginit synth folders, RGB-D folders); "
                                   "where the input has ground-truth poses (also without depth: KITTI), 'pose': PoseNet's median "
                                   "frame-to-frame rotation error, translation direction error and translation "
                                   "scale, and 'pose_over_depth_scale' (1 = the two priors share one scale).",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--priors", required=True)
    p.add_argument("--input", required=True, nargs="+", help="folders with ground-truth depth and/or poses")
    p.add_argument("--stride", type=int, default=1, help="evaluate every N-th frame")
    p.add_argument("--device", default="cpu")
    p.set_defaults(func=_cmd_eval_depth)


def _cmd_eval_depth(args) -> int:
    from sginit_ros.data.sources import open_source
    from sginit_ros.priors.api import Priors
    from sginit_ros.eval.depth_metrics import evaluate_depth
    from sginit_ros.eval.pose_metrics import evaluate_pose

    priors = Priors.from_file(args.priors, args.device)
    results = {}
    for path in args.input:
        source = open_source(Path(path))
        has_depth, has_poses = getattr(source, "has_depth", False), getattr(source, "gt_poses", None) is not None
        if not has_depth and not has_poses:
            raise DataError(f"{path} has neither ground-truth depth nor poses to evaluate against")
        # a recording with poses only (kitti_seq_a) gets the pose section alone
        results[path] = evaluate_depth(priors, source, stride=max(1, args.stride)) if has_depth else {}
        if has_poses:
            pose = evaluate_pose(priors, source, stride=max(1, args.stride))
            results[path]["pose"] = pose
            if "median_scale" in results[path]:
                results[path]["pose_over_depth_scale"] = pose["median_scale"] / results[path]["median_scale"]
    with_depth = {k: r for k, r in results.items() if "abs_rel" in r}
    if len(with_depth) > 1:
        keys = ("abs_rel", "sq_rel", "rmse", "delta1")
        n = sum(r["frames"] for r in with_depth.values())
        results["mean"] = {k: sum(r[k] * r["frames"] for r in with_depth.values()) / n for k in keys}
        results["mean"]["frames"] = n
    print(json.dumps(results if len(results) > 1 else results[args.input[0]], indent=2))
    return 0


def _add_depth_png(sub):
    p = sub.add_parser("depth-png", help="a figure of DepthNet's inverse depth on some frames of a recording",
                       description="Write a PNG with one row per frame: the image at the checkpoint's working "
                                   "size (after --crop) and DepthNet's inverse depth. For recordings without "
                                   "ground truth, to look at what the priors see.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_input_arguments(p, "any recording `sginit run` takes")
    p.add_argument("--priors", default=None, help="checkpoint (default: the shipped one)")
    p.add_argument("--frames", type=int, nargs="+", default=None, metavar="N",
                   help="frame indices (default: five spread over the recording)")
    p.add_argument("--crop", type=float, default=-1.0, metavar="Y",
                   help="the crop the priors were trained with (as `sginit train --crop`); -1: resize as they are")
    p.add_argument("--out", required=True, type=Path, help="new PNG file")
    p.set_defaults(func=_cmd_depth_png)


def _cmd_depth_png(args) -> int:
    from sginit_ros.eval.plots import plot_prior_depth
    from sginit_ros.priors.api import Priors
    from sginit_ros.priors.shipped import resolve_priors_path

    if args.out.exists():
        raise DataError(f"{args.out} exists; choose a new file")
    _check_crop(args.crop)
    priors = Priors.from_file(resolve_priors_path(args.priors))
    source = open_input(args)
    n = len(source)
    frames = args.frames or sorted({round(k * (n - 1) / 4) for k in range(5)})
    drawn = plot_prior_depth(args.out, priors, source, frames, (priors.meta.height, priors.meta.width), args.crop)
    if not drawn:
        raise DataError(f"none of the frames {frames} is in the recording ({n} frames)")
    print(json.dumps({"out": str(args.out), "frames": drawn}, indent=2))
    return 0


def _add_zero_shot_sim(sub):
    p = sub.add_parser("zero-shot-sim", help="SIMULATED zero-shot pseudo-depth from ground truth (benchmarks/tests)",
                       description="Write one disparity .npy per frame made from ground-truth depth: unknown scale "
                                   "and shift, blurred edges, smooth warps, noise, like a relative-depth model's "
                                   "output. For benchmarks and tests only; it is not a depth model.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--input", required=True, type=Path, help="folder with ground-truth depth (sginit synth)")
    p.add_argument("--out", required=True, type=Path, help="new folder to write")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_zero_shot_sim)


def _cmd_zero_shot_sim(args) -> int:
    from sginit_ros.data.sources import open_source
    from sginit_ros.training.zero_shot import write_simulated

    print(json.dumps(write_simulated(open_source(args.input), args.out, args.seed), indent=2))
    return 0


def _add_import(sub):
    p = sub.add_parser("import-priors", help="convert Monodepth2 or SC-Depth weights into an sginit checkpoint",
                       description="Read a Monodepth2 model folder (encoder.pth, depth.pth, pose_encoder.pth, "
                                   "pose.pth) or an SC-Depth Lightning .ckpt as data only and write one sginit "
                                   "priors checkpoint.",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--monodepth2", type=Path, help="Monodepth2 model folder")
    g.add_argument("--sc-depth", type=Path, help="SC-Depth .ckpt file")
    p.add_argument("--size", type=size_type, default=(256, 832), help="SC-Depth training HEIGHTxWIDTH")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--half", action="store_true")
    p.set_defaults(func=_cmd_import)


def _cmd_import(args) -> int:
    from sginit_ros.priors.checkpoint import import_monodepth2, import_sc_depth

    if args.out.exists():
        raise DataError(f"{args.out} exists; choose a new file")
    ckpt = import_monodepth2(args.monodepth2) if args.monodepth2 else import_sc_depth(args.sc_depth, args.size)
    ckpt.save(args.out, half=args.half)
    print(json.dumps({"out": str(args.out), "source": ckpt.meta.source,
                      "size": [ckpt.meta.height, ckpt.meta.width]}, indent=2))
    return 0


def add_commands(sub) -> None:
    _add_train(sub)
    _add_eval_depth(sub)
    _add_depth_png(sub)
    _add_zero_shot_sim(sub)
    _add_import(sub)
