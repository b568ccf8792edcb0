"""The map's bookkeeping: keyframes, the active window and its edges, map sessions (a new one
after loss or a camera change), retirement from the window, DROID's removal of redundant
keyframes, and the per-frame log the final trajectory is built from. The optimisation
(backend/) changes poses and depths; this module decides which keyframes exist and how
they are connected."""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np
import torch

from sginit_ros.config import FrontendConfig
from sginit_ros.frontend.frame_log import FrameLog
from sginit_ros.frontend.types import Keyframe, Trajectory
from sginit_ros.geometry.flow import compose_flows, invert_flow
from sginit_ros.geometry.lie import se3_interpolate, se3_inv
from sginit_ros.geometry.projective import frame_distance


def band_pairs(count: int, radius: int) -> list[tuple[int, int]]:
    """Index pairs (n, m), n != m, at most radius apart, in row order: the warm-up's and the
    global BA's graph over `count` keyframes."""
    return [(n, m) for n in range(count) for m in range(max(0, n - radius), min(count, n + radius + 1)) if m != n]


class KeyframeGraph:
    """forget(keyframe id): the update operator drops what it cached for a keyframe that left.
    keep_retired_depth=False (vo_node): a keyframe leaving the window keeps its pose only, as
    nothing live writes keyframes.npz or runs the final global BA."""

    def __init__(self, cfg: FrontendConfig, forget: Callable[[int], None], keep_retired_depth: bool = True):
        self.cfg = cfg
        self._forget = forget
        self.keep_retired_depth = keep_retired_depth
        self.generation = -1  # bumped by every clear and new session: a mapping run planned before is void
        self.clear()

    def clear(self) -> None:
        self.keyframes: dict[int, Keyframe] = {}
        self.active: list[int] = []
        self.edges: list[tuple[int, int]] = []
        self.pending: list[int] = []  # keyframes the mapper has not planned yet
        self.optimizing: list[int] = []  # keyframes planned, whose optimisation is not written back yet
        self.frames = FrameLog()
        self.session_anchor: dict[int, np.ndarray] = {0: np.eye(4)}  # T_world_map per session
        self.session = 0
        self.initialized = False  # the session's map has finished its warm-up
        self.next_id = 0
        self.removed_keyframes = 0
        self._retired_with_image: deque[int] = deque()  # oldest first (final global BA only)
        self.generation += 1

    # ------------------------------------------------------------------ growth
    def add(self, kf: Keyframe) -> None:
        self.next_id = kf.id + 1
        self.keyframes[kf.id] = kf
        self.active.append(kf.id)
        self.frames.append(kf.frame_index, kf.stamp_ns, kf.id, True, np.eye(4))
        self.pending.append(kf.id)

    def add_frame(self, index: int, stamp_ns: int, keyframe_id: int, T_kf_cam: np.ndarray) -> None:
        self.frames.append(index, stamp_ns, keyframe_id, False, T_kf_cam)

    def warmup_edges(self) -> list[tuple[int, int]]:
        """The warm-up's graph over the active keyframes: every pair up to init_edge_radius apart."""
        ids = self.active
        return [(ids[n], ids[m]) for n, m in band_pairs(len(ids), self.cfg.init_edge_radius)]

    def connect_warmup(self) -> None:
        self.edges = self.warmup_edges()

    def connect_new(self, new_ids: list[int]) -> None:
        """Edges both ways from each new keyframe to its edge_radius predecessors; then the window
        keeps its newest window_keyframes (older ones retire; pending ones, newer, do not count)."""
        for kid in new_ids:
            if kid not in self.active:
                continue
            p = self.active.index(kid)
            for k in range(1, min(self.cfg.edge_radius, p) + 1):
                other = self.active[p - k]
                self.edges += [(kid, other), (other, kid)]
        while len(self.active) - len(self.pending) > self.cfg.window_keyframes:
            self.retire(self.active.pop(0))
        self.edges = [(i, j) for i, j in self.edges if i in self.active and j in self.active]

    def new_session(self, last_pose: np.ndarray) -> None:
        """A new map anchored at the last pose (after loss or a camera change)."""
        for kid in self.active:
            self.retire(kid)
        self.session += 1
        self.session_anchor[self.session] = last_pose.copy()
        self.active, self.edges = [], []
        self.pending, self.optimizing = [], []
        self.generation += 1
        self.initialized = False

    def retire(self, kid: int) -> None:
        """Bounded memory: a keyframe leaving the window keeps its pose and a float32 copy of
        its depth only (in the window they are views of the stacked BA tensors, whose whole
        storage a view keeps alive). With the final global BA on, the newest global_ba_keyframes
        also keep their image (and their depth, even without keep_retired_depth)."""
        kf = self.keyframes[kid]
        kf.flow_from_prev = kf.disp_prior = kf.prior_disp = kf.depth_input = None
        for_global_ba = self.cfg.final_global_ba
        kf.G = kf.G.clone()
        kf.disp = kf.disp.to(torch.float32, copy=True) if (self.keep_retired_depth or for_global_ba) else None
        if not for_global_ba:
            kf.image = None
            self._forget(kid)
            return
        # only the images (and the operator's last looks at the edges) the global BA can still reach
        self._retired_with_image.append(kid)
        while len(self._retired_with_image) > self.cfg.global_ba_keyframes:
            old_id = self._retired_with_image.popleft()
            self._forget(old_id)
            old = self.keyframes.get(old_id)
            if old is not None:
                old.image = None
                if not self.keep_retired_depth:
                    old.disp = None

    def remove_redundant(self, K_ba: torch.Tensor) -> None:
        """DROID's test after a window round: when the keyframes either side of the third-newest
        optimised one are closer than 2 x keyframe_removal_px, it adds no baseline; it leaves the
        graph (its neighbours get an edge instead) and its frame is interpolated like a non-keyframe."""
        if self.cfg.keyframe_removal_px <= 0:
            return
        mapped = self.mapped_ids()[2:]  # (never a gauge keyframe)
        if len(mapped) < 3:
            return
        a, r, b = (self.keyframes[k] for k in (self.active[self.active.index(mapped[-3]) - 1], *mapped[-3:-1]))
        if frame_distance(a.G, b.G, a.disp, b.disp, K_ba) >= 2 * self.cfg.keyframe_removal_px:
            return
        self.active.remove(r.id)
        self.edges = [e for e in self.edges if r.id not in e]
        self.edges += [e for e in ((a.id, b.id), (b.id, a.id)) if e not in self.edges]
        if r.flow_from_prev is not None and b.flow_from_prev is not None:
            b.flow_from_prev = compose_flows(r.flow_from_prev, b.flow_from_prev)
        else:
            b.flow_from_prev = None
        b.prior_step = None  # (PoseNet's step was from r)
        self._forget(r.id)
        self.frames.rebase(r.id, a.id, (a.G @ se3_inv(r.G)).numpy())  # r's frame and those tracked against it
        del self.keyframes[r.id]
        self.removed_keyframes += 1

    # ------------------------------------------------------------------ queries
    def world_pose(self, kf: Keyframe) -> np.ndarray:
        return self.session_anchor[kf.session] @ se3_inv(kf.G).numpy()

    def mapped_ids(self) -> list[int]:
        """The active keyframes the mapper has optimised, oldest first (pending and optimizing ones are newer)."""
        return [k for k in self.active if k not in self.pending and k not in self.optimizing]

    def keyframes_before(self, kid: int) -> list[Keyframe]:
        """The active keyframes older than kid: the history its depth prior is scaled over."""
        return [self.keyframes[k] for k in self.active if k < kid]

    def chain_flow(self, i: int, j: int) -> np.ndarray | None:
        """Full-resolution flow from keyframe i to j composed from the motion-filter flows
        between consecutive active keyframes (None where the chain is incomplete)."""
        pos = {k: n for n, k in enumerate(self.active)}
        a, b = pos.get(i), pos.get(j)
        if a is None or b is None or a == b:
            return None
        lo, hi = min(a, b), max(a, b)
        flow = None
        for n in range(lo + 1, hi + 1):
            step = self.keyframes[self.active[n]].flow_from_prev
            if step is None:
                return None
            flow = step.copy() if flow is None else compose_flows(flow, step)  # (never the stored array)
        return flow if a < b else invert_flow(flow)

    def trajectory(self) -> Trajectory:
        """Every frame's pose: keyframes as refined, the frames between two keyframes of one
        session interpolated between them, later ones relative to their keyframe."""
        log = self.frames
        ids, is_kf, stamps = log.view("keyframe_id"), log.view("is_keyframe"), log.view("stamp_ns")
        T_kf_cam = log.view("T_kf_cam")
        # The next keyframe of every frame, in one backward pass.
        next_kf: list[Keyframe | None] = [None] * len(log)
        upcoming = None
        for n in range(len(log) - 1, -1, -1):
            next_kf[n] = upcoming
            if is_kf[n]:
                upcoming = self.keyframes[int(ids[n])]
        poses = []
        for n, nkf in enumerate(next_kf):
            ref = self.keyframes[int(ids[n])]
            T = self.world_pose(ref)
            if not is_kf[n]:
                stamp = int(stamps[n])
                if nkf is not None and nkf.session == ref.session and nkf.stamp_ns > ref.stamp_ns:
                    a = (stamp - ref.stamp_ns) / (nkf.stamp_ns - ref.stamp_ns)
                    T = se3_interpolate(torch.from_numpy(T), torch.from_numpy(self.world_pose(nkf)), float(a)).numpy()
                else:
                    T = T @ T_kf_cam[n]
            poses.append(T)
        return Trajectory(stamps.copy(), np.stack(poses) if poses else np.zeros((0, 4, 4)), is_kf.copy(),
                          log.view("index").copy())

    def history(self, last: int | None = None) -> list[tuple[int, np.ndarray]]:
        """(stamp_ns, current refined T_world_cam) of the newest `last` keyframes, oldest first."""
        kfs = list(self.keyframes.values())  # (ids ascend: insertion order)
        if last is not None:
            kfs = kfs[-last:] if last > 0 else []
        if not kfs:
            return []
        # one batched inverse: per keyframe it held the lock for ~27 ms at 939 keyframes
        T_map_cam = se3_inv(torch.stack([kf.G for kf in kfs])).numpy()
        anchors = np.stack([self.session_anchor[kf.session] for kf in kfs])
        return list(zip((kf.stamp_ns for kf in kfs), anchors @ T_map_cam))

    def newest_mapped(self) -> tuple[int, np.ndarray] | None:
        """(stamp_ns, BA-grid inverse depth) of the newest keyframe the mapper has optimised."""
        if not self.initialized:
            return None
        mapped = self.mapped_ids()
        if not mapped:
            return None
        kf = self.keyframes[mapped[-1]]
        return kf.stamp_ns, kf.disp.numpy().astype(np.float32)

    def depths(self) -> dict[int, np.ndarray]:
        """Frame index -> BA-grid inverse depth of every keyframe (float32; retired ones only
        with keep_retired_depth)."""
        return {kf.frame_index: kf.disp.numpy().astype(np.float32) for kf in self.keyframes.values()
                if kf.disp is not None}
