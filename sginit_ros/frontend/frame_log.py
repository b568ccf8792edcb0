"""Every tracked frame's place in the map, in flat arrays: its reference keyframe and its
pose relative to it (identity for keyframes). The final trajectory is built from it; at
10 Hz it grows by about 1.5 kB a second, a Python object per frame would take several
times that."""
from __future__ import annotations

import numpy as np


class FrameLog:
    def __init__(self, capacity: int = 256):
        self._n = 0
        self.index = np.zeros(capacity, np.int64)
        self.stamp_ns = np.zeros(capacity, np.int64)
        self.keyframe_id = np.zeros(capacity, np.int64)  # its own id for keyframes, else the reference keyframe
        self.is_keyframe = np.zeros(capacity, bool)
        self.T_kf_cam = np.zeros((capacity, 4, 4), np.float64)

    def __len__(self) -> int:
        return self._n

    def append(self, index: int, stamp_ns: int, keyframe_id: int, is_keyframe: bool, T_kf_cam: np.ndarray) -> None:
        if self._n == len(self.index):
            self._grow()
        n = self._n
        self.index[n], self.stamp_ns[n], self.keyframe_id[n], self.is_keyframe[n] = index, stamp_ns, keyframe_id, \
            is_keyframe
        self.T_kf_cam[n] = T_kf_cam
        self._n += 1

    def _grow(self) -> None:
        for name in ("index", "stamp_ns", "keyframe_id", "is_keyframe", "T_kf_cam"):
            old = getattr(self, name)
            new = np.zeros((2 * len(old),) + old.shape[1:], old.dtype)
            new[:len(old)] = old
            setattr(self, name, new)

    def rebase(self, removed: int, onto: int, T_onto_removed: np.ndarray) -> None:
        """The frames of keyframe `removed` (its own included, as a non-keyframe now) are tracked
        against `onto` instead; only the frames after onto's own are searched."""
        for n in range(self._n - 1, -1, -1):
            kid = self.keyframe_id[n]
            if kid == removed:
                self.keyframe_id[n], self.is_keyframe[n] = onto, False
                self.T_kf_cam[n] = T_onto_removed @ self.T_kf_cam[n]
            elif kid == onto:
                break

    def view(self, name: str) -> np.ndarray:
        """The first len(self) entries of a column (a view: callers must not keep it across appends)."""
        return getattr(self, name)[:self._n]
