"""Writes a synthetic drive in the official KITTI odometry layout (+ depth, masks)."""
from __future__ import annotations

import json
import multiprocessing as mp
import shutil
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from sginit_ros.data.frame import DataError
from sginit_ros.data.synth.sequence import SyntheticSequence
from sginit_ros.data.trajectory_io import write_kitti_poses

DEPTH_SCALE = 256.0  # KITTI depth PNG: uint16, metres x 256, 0 = no depth
PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1]  # lossless either way; level 1 is several times faster


def write_calib(path: Path, K: np.ndarray) -> None:
    """P0..P3 with the same intrinsics and no baseline: a monocular rig."""
    P = np.hstack([K, np.zeros((3, 1))]).ravel()
    path.write_text("".join(f"P{i}: " + " ".join(f"{v:.12e}" for v in P) + "\n" for i in range(4)))


def encode_depth_png(depth_m: np.ndarray) -> np.ndarray:
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d * DEPTH_SCALE), 0, 65535).astype(np.uint16)


def decode_depth_png(raw: np.ndarray) -> np.ndarray:
    """Metres, float32; 0 where the file holds no depth."""
    return raw.astype(np.float32) / DEPTH_SCALE


# Worker state for the process pool: each worker builds the (deterministic) sequence once.
_WORKER: dict = {}


def _init_worker(kwargs: dict, seq_dir: str) -> None:
    cv2.setNumThreads(1)
    _WORKER["seq"] = SyntheticSequence(**kwargs, render_threads=1)  # the processes use the cores
    _WORKER["dir"] = Path(seq_dir)


def _render_and_write(i: int) -> int:
    seq: SyntheticSequence = _WORKER["seq"]
    d: Path = _WORKER["dir"]
    f = seq.render(i)
    cv2.imwrite(str(d / "image_2" / f"{i:06d}.png"), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR), PNG_FAST)
    cv2.imwrite(str(d / "depth_2" / f"{i:06d}.png"), encode_depth_png(f.depth), PNG_FAST)
    if seq.has_moving_objects:
        cv2.imwrite(str(d / "mask_2" / f"{i:06d}.png"), f.moving.astype(np.uint8) * 255, PNG_FAST)
    return i


def write_synthetic_kitti(out: str | Path, seq_kwargs: dict, sequence: str = "00", force: bool = False,
                          workers: int = 2, progress: Callable[[int], None] | None = None) -> dict:
    """Render and write; returns a summary of what was written."""
    out = Path(out)
    seq_dir = out / "sequences" / sequence
    pose_file = out / "poses" / f"{sequence}.txt"
    if seq_dir.exists() or pose_file.exists():
        if not force:
            raise DataError(f"{seq_dir} already exists; pass --force to overwrite it")
        shutil.rmtree(seq_dir, ignore_errors=True)
        pose_file.unlink(missing_ok=True)
    seq = SyntheticSequence(**seq_kwargs)
    subdirs = ["image_2", "depth_2"] + (["mask_2"] if seq.has_moving_objects else [])
    for sub in subdirs:
        (seq_dir / sub).mkdir(parents=True, exist_ok=True)
    pose_file.parent.mkdir(parents=True, exist_ok=True)
    write_calib(seq_dir / "calib.txt", seq.K)
    np.savetxt(seq_dir / "times.txt", seq.drive.frame_times, fmt="%.6e")
    write_kitti_poses(pose_file, seq.poses)

    indices = range(len(seq))
    if workers > 1:
        ctx = mp.get_context("spawn")  # no fork: callers may hold threads (rclpy, torch)
        with ctx.Pool(workers, initializer=_init_worker, initargs=(seq_kwargs, str(seq_dir))) as pool:
            for i in pool.imap_unordered(_render_and_write, indices, chunksize=4):
                if progress:
                    progress(i)
    else:
        _WORKER.update(seq=seq, dir=seq_dir)
        for i in indices:
            _render_and_write(i)
            if progress:
                progress(i)
    summary = {
        "root": str(out), "sequence": sequence, "frames": len(seq), "preset": seq.preset.name,
        "seed": seq.seed, "size": list(seq.size), "fps": seq.fps,
        "path_length_m": round(seq.path_length(), 3), "K": seq.K.tolist(),
        "written": [str(seq_dir / s) for s in subdirs] + [str(seq_dir / "calib.txt"),
                                                          str(seq_dir / "times.txt"), str(pose_file)],
    }
    (seq_dir / "synth.json").write_text(json.dumps(summary, indent=2))
    return summary
