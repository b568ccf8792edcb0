"""Pseudo-depth maps from a zero-shot depth model, read from a folder (one
file per frame), and the `simulated` provider used by benchmarks and tests.

The simulated provider is NOT a depth model: it degrades ground-truth depth
the way a relative-depth network's output is degraded (unknown scale and
shift, blur at edges, smooth warps, noise) so that guidance can be measured
without downloadable weights."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from sginit_ros.data.frame import DataError
from sginit_ros.data.image_codec import read_image_file

DEPTH_SUFFIXES = (".npy", ".npz", ".png", ".tif", ".tiff", ".exr", ".pfm")
SIMULATED_MARKER = "SIMULATED_ZERO_SHOT.json"


def read_depth_file(path: Path) -> np.ndarray:
    """float32 H×W from .npy/.npz/.png/.tif/.exr/.pfm; non-finite or ≤0 become 0 (invalid)."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                arr = z[z.files[0]]
        else:
            arr = read_image_file(path, cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    except (ValueError, OSError) as exc:
        raise DataError(f"cannot read depth file {path}: {exc}") from None
    arr = np.asarray(arr, dtype=np.float32).squeeze()
    if arr.ndim == 3:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise DataError(f"{path}: depth must be a single-channel image, got shape {arr.shape}")
    arr[~np.isfinite(arr) | (arr <= 0)] = 0.0
    return arr


class PseudoDepthFolder:
    """Pseudo-depth per frame, matched to frames in sorted file order.

    kind 'depth' (larger = farther) or 'disparity' (larger = nearer, as
    MiDaS-like models write); both are returned as depth-like maps."""

    def __init__(self, folder: str | Path, frames: int, kind: str = "auto"):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataError(f"zero-shot folder {self.folder} does not exist")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in DEPTH_SUFFIXES)
        if len(self.files) != frames:
            raise DataError(f"{self.folder} has {len(self.files)} depth files for {frames} frames "
                            f"(expected one per frame, {', '.join(DEPTH_SUFFIXES)})")
        if kind == "auto":
            marker = self.folder / SIMULATED_MARKER
            kind = json.loads(marker.read_text())["kind"] if marker.is_file() else "depth"
        if kind not in ("depth", "disparity"):
            raise DataError(f"zero-shot kind must be depth or disparity, got {kind!r}")
        self.kind = kind

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, i: int) -> np.ndarray:
        arr = read_depth_file(self.files[i])
        if self.kind == "disparity":
            valid = arr > 0
            arr = np.where(valid, 1.0 / np.maximum(arr, 1e-6), 0.0).astype(np.float32)
        return arr


def simulate_relative_depth(depth: np.ndarray, rng: np.random.Generator, max_depth: float = 80.0) -> np.ndarray:
    """Ground-truth depth (0 = none/sky) -> an affine-ambiguous, edge-blurred,
    smoothly warped, noisy disparity map like a relative-depth model's output."""
    h, w = depth.shape
    disp = np.where(depth > 0, 1.0 / np.clip(depth, 0.5, max_depth), 1.0 / max_depth * 0.5).astype(np.float32)
    disp = cv2.GaussianBlur(disp, (0, 0), sigmaX=max(1.0, w / 320.0))  # soft object boundaries
    coarse = rng.normal(0, 1, (4, 8)).astype(np.float32)
    warp = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    disp = disp * (1.0 + 0.08 * warp)  # low-frequency distortion
    # Relative-depth networks err smoothly, not per pixel: white noise would make the
    # surface normals of the map (the normal loss's target) meaningless.
    sigma = max(1.5, w / 160.0)
    noise = cv2.GaussianBlur(rng.normal(0, 1, disp.shape).astype(np.float32), (0, 0), sigmaX=sigma)
    noise /= max(float(noise.std()), 1e-6)
    disp = disp * (1.0 + 0.03 * noise)
    scale, shift = rng.uniform(0.5, 2.0), rng.uniform(0.0, 0.3) * float(np.median(disp))
    return np.clip(scale * disp + shift, 1e-4, None).astype(np.float32)


def write_simulated(source, out: str | Path, seed: int = 0, progress=None) -> dict:
    """Write one simulated disparity .npy per frame of a source with ground-truth depth."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DataError(f"{out} is not empty; choose a new folder")
    if not getattr(source, "has_depth", False):
        raise DataError("the simulated zero-shot provider needs ground-truth depth (e.g. a `sginit synth` folder)")
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(len(source)):
        depth = source.depth(i)
        if depth is None:
            raise DataError(f"frame {i} has no ground-truth depth")
        np.save(out / f"{i:06d}.npy", simulate_relative_depth(depth, rng))
        if progress:
            progress(i)
    (out / SIMULATED_MARKER).write_text(json.dumps(
        {"provider": "simulated", "kind": "disparity", "seed": seed,
         "note": "degraded ground truth for benchmarks and tests, not a depth model's output"}, indent=2))
    return {"out": str(out), "frames": len(source), "kind": "disparity", "provider": "simulated"}
