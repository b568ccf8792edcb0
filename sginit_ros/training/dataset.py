"""Training triplets (t−1, t, t+1) from any frame source, held in memory at
the training size, with optional pseudo-depth per frame."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from sginit_ros.data.frame import DataError, fit_frame
from sginit_ros.data.sources import open_source
from sginit_ros.training.zero_shot import PseudoDepthFolder


@dataclass
class Sequence:
    images: np.ndarray  # N×H×W×3 uint8 at the training size
    K: np.ndarray  # 3×3 at the training size
    pseudo: np.ndarray | None  # N×H×W float32 depth-like, 0 = invalid
    name: str
    rotations: np.ndarray | None = None  # (N-1)×3 two-view rotation vectors of T_{t+1,t} (epipolar.py)
    rotations_valid: np.ndarray | None = None  # (N-1,) bool


def load_sequence(spec, size: tuple[int, int], zero_shot: str | None = None, zero_shot_kind: str = "auto",
                  progress=None, rotations: bool = False, intrinsics=None, crop_center_y: float = -1.0) -> Sequence:
    """spec: an input (data.sources.open_source: a recording's path or synth:...) or an opened frame source.
    rotations: also compute the two-view rotation targets of consecutive frames; intrinsics: K for
    inputs without their own; crop_center_y: as frontend.crop_center_y (the same crop at inference)."""
    source = open_source(spec, intrinsics=intrinsics) if isinstance(spec, str) else spec
    spec = spec if isinstance(spec, str) else getattr(spec, "name", type(spec).__name__)
    images, K = [], None
    for frame in source:
        f = fit_frame(frame, size, crop_center_y)
        im = f.image if f.image.ndim == 3 else np.repeat(f.image[..., None], 3, axis=2)
        if K is not None and not np.allclose(K, f.K, rtol=1e-3):
            raise DataError(f"{spec}: intrinsics change inside the recording; split it into parts")
        images.append(im)
        K = f.K
        if progress:
            progress(1)
    if len(images) < 3:
        raise DataError(f"{spec}: needs at least 3 frames for triplets, has {len(images)}")
    pseudo = None
    if zero_shot and zero_shot != "none":
        folder = PseudoDepthFolder(zero_shot, len(images), zero_shot_kind)
        pseudo = np.stack([cv2.resize(folder[i], (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
                           for i in range(len(folder))])
    seq = Sequence(np.stack(images), K.astype(np.float32), pseudo, spec)
    if rotations:
        from sginit_ros.training.epipolar import consecutive_rotations

        seq.rotations, seq.rotations_valid = consecutive_rotations(seq.images, seq.K)
    return seq


class TripletDataset(torch.utils.data.Dataset):
    """Item: images 3×3×H×W float in [0, 1] (t−1, t, t+1), K, and pseudo depth of t."""

    def __init__(self, sequences: list[Sequence]):
        self.sequences = sequences
        self.index = [(s, t) for s, seq in enumerate(sequences) for t in range(1, len(seq.images) - 1)]
        # a recording without guidance (real video) gets zero pseudo-depth: every pixel invalid, so
        # its guidance losses vanish while the others' count
        self.has_pseudo = any(seq.pseudo is not None for seq in sequences)
        self.has_rotations = all(seq.rotations is not None for seq in sequences)

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        s, t = self.index[i]
        seq = self.sequences[s]
        imgs = torch.from_numpy(seq.images[t - 1:t + 2]).permute(0, 3, 1, 2).float() / 255.0
        item = {"images": imgs, "K": torch.from_numpy(seq.K)}
        if self.has_pseudo:
            item["pseudo"] = torch.from_numpy(seq.pseudo[t])[None] if seq.pseudo is not None else \
                torch.zeros((1, *seq.images.shape[1:3]), dtype=torch.float32)
        if self.has_rotations:  # pairs (t-1, t) and (t, t+1)
            item["rotations"] = torch.from_numpy(seq.rotations[t - 1:t + 1])
            item["rotations_valid"] = torch.from_numpy(seq.rotations_valid[t - 1:t + 1])
        return item
