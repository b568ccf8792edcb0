"""What every `sginit` command shares: the progress bar, the argument types, the output folder."""
from __future__ import annotations

import argparse
import sys
import time
from contextlib import contextmanager


@contextmanager
def progress(total: int, desc: str):
    """A progress bar on stderr; without a terminal (a log, CI) a line when the first frame is done
    and one when the stage ends. Nothing before the first frame, so that a refusal (an existing
    output, a broken checkpoint) stays the one line the user sees. Yields a per-frame callback."""
    from tqdm import tqdm

    bar = None
    t0 = time.perf_counter()

    def step(_i):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=desc, unit="frame", file=sys.stderr, dynamic_ncols=True, disable=None)
            if bar.disable:
                print(f"{desc}: {total} frames ...", file=sys.stderr, flush=True)
        bar.update(1)

    try:
        yield step
    finally:
        if bar is not None:
            bar.close()
            if bar.disable:
                print(f"{desc}: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)


def size_type(text: str) -> tuple[int, int]:
    from sginit_ros.geometry.camera import parse_size

    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def intrinsics_type(text: str):
    from sginit_ros.data.frame import DataError
    from sginit_ros.data.image_folder import parse_intrinsics

    try:
        return parse_intrinsics(text)
    except DataError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def add_input_arguments(p, help_text: str, bag_topic: bool = True, names=("--input",)) -> None:
    """--input and the flags that pick what inside it to read (data.sources.open_source)."""
    p.add_argument(*names, dest="input", required=True, help=help_text)
    p.add_argument("--sequence", default="00", help="KITTI sequence (official layout)")
    p.add_argument("--camera", default="2", help="KITTI camera index, or l/r for the flat layout")
    if bag_topic:
        p.add_argument("--image-topic", dest="input_topic", default=None, help="image topic of a bag with several")
    p.add_argument("--intrinsics", type=intrinsics_type, default=None, metavar="FX,FY,CX,CY",
                   help="camera intrinsics at the images' size: needed for a video, overrides a folder's K.txt")


def open_input(args):
    from sginit_ros.data.sources import open_source

    return open_source(args.input, args.sequence, args.camera, getattr(args, "input_topic", None), args.intrinsics)


INPUT_KINDS = ("rosbag2 (directory or .mcap), video (mp4/avi/mkv, with --intrinsics), KITTI folder, "
               "RGB-D folder, folder of PNG/JPEG frames (+ K.txt or --intrinsics), or synth:PRESET:SEED[:FRAMES]")


def add_output_arguments(p, root: str, kind: str) -> None:
    p.add_argument("--out", default=None, help=f"output folder (new or empty); default: a new {root}/{kind}-TIMESTAMP "
                                               f"folder, with {root}/latest pointing at it")
    p.add_argument("--results-root", default=root, help="where the timestamped folders go when --out is not given")
    p.add_argument("--force", action="store_true", help="empty a non-empty --out folder first")


def output_folder(args, kind: str):
    """A callable making the run's folder (results.py's rule), for after the run is known to start."""
    from sginit_ros.results import results_folder

    return lambda: results_folder(args.out, args.results_root, kind, args.force)
