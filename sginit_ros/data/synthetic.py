"""In-memory frame source over a rendered synthetic drive (for tests and benchmarks)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from sginit_ros.data.frame import Frame
from sginit_ros.data.synth.sequence import SynthFrame, SyntheticSequence


class SyntheticSource:
    """Same interface as the file sources: len, indexing, gt_poses, depth(i). The last
    `cached_frames` renders are kept (None: every one, for a short drive read many times over)."""

    def __init__(self, preset: str = "urban", frames: int = 100, seed: int = 0, cached_frames: int | None = 8,
                 **kwargs):
        self.sequence = SyntheticSequence(preset, frames, seed, **kwargs)
        self.K = self.sequence.K
        self.stamps_ns = self.sequence.stamps_ns
        self.gt_poses = self.sequence.poses
        self._render = lru_cache(maxsize=cached_frames)(self.sequence.render)

    def __len__(self) -> int:
        return len(self.sequence)

    def rendered(self, i: int) -> SynthFrame:
        return self._render(i)

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        return Frame(self._render(i).image, int(self.stamps_ns[i]), self.K.copy(), i)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    @property
    def has_depth(self) -> bool:
        return True

    def depth(self, i: int) -> np.ndarray:
        return self._render(i).depth

    def moving_mask(self, i: int) -> np.ndarray:
        return self._render(i).moving
