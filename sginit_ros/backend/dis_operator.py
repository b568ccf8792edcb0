"""The classical, weight-free update operator: OpenCV DIS optical flow between
two keyframes, initialised with the flow the current estimate induces (the
paper's initial flow guess; when an edge is recomputed, by default DIS measures
only the remainder, against the second image warped by that flow), reduced to the BA grid, with confidence
from forward-backward consistency and photometric error, zero out of view.

An `UpdateOperator` returns, for each edge (i, j), target coordinates in
frame j on the BA grid and per-channel weights. A learned operator plugs in
with the same interface.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Protocol

import cv2
import numpy as np

from sginit_ros.geometry.flow import (compose_flows, flow_pair_on_grid, full_grid, invert_flow, make_dis, sample_at,
                                      upsample_flow)


class UpdateOperator(Protocol):
    def targets(self, images: dict[int, np.ndarray], edges: list[tuple[int, int]],
                induced: np.ndarray, hint=None) -> tuple[np.ndarray, np.ndarray]:
        """induced: (E, h, w, 2) BA-grid flow of the current estimate per edge; hint(i, j):
        an optional full-resolution flow guess for an edge seen for the first time.
        Returns targets (E, h, w, 2) (BA-grid coordinates in frame j) and weights (E, h, w, 2)."""

    def remeasure(self, images: dict[int, np.ndarray], edges: list[tuple[int, int]], induced: np.ndarray,
                  reuse_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """targets() for every edge afresh from the estimate (but those whose cached look started
        within reuse_px of it), caching nothing: the final global BA's measurement."""

    def forget(self, keyframe_id: int) -> None:
        """Drop what is cached for a keyframe that left the graph."""


@dataclass
class DisParams:
    preset: str = "medium"
    fb_sigma: float = 0.5  # full-resolution pixels; outliers must be weighted hard (lessons)
    photo_sigma: float = 12.0  # grey levels
    recompute_threshold: float = 0.25  # BA-grid pixels of change in the induced flow
    recompute_window: int = 0  # > 0: edges between older keyframes keep their flow (ids grow with time)
    prewarp: bool = True  # a recomputed edge's DIS measures the residual after warping by the initial flow
    threads: int = 1  # edges (or an edge's two directions) measured at once, each thread with its own DIS
    residual_preset: str = ""  # DIS preset of the prewarped looks (a small remainder to measure); "" = preset


class DisFlowOperator:
    def __init__(self, downsample: int, params: DisParams | None = None):
        self.s = int(downsample)
        self.p = params or DisParams()
        self._local = threading.local()  # a DIS object keeps per-call buffers: one per thread
        self._dis(), self._dis(residual=True)  # an unknown preset fails here
        self._pool = _shared_pool(self.p.threads) if self.p.threads > 1 else None
        self._cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._ahead: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # look_ahead's
        self.flow_calls = 0
        self.looks_taken = 0  # looks taken ahead that a first round then used

    def forget(self, keyframe_id: int) -> None:
        for store in (self._cache, self._ahead):
            for key in [k for k in store if keyframe_id in k]:
                del store[key]

    def look_ahead(self, images, edges, induced, hint=None) -> None:
        """targets()' first look at edges of a graph not optimised yet (a warm-up being collected,
        while the mapper would idle), kept aside: the next targets() call takes each as its own
        first look where the estimate still induces exactly the same flow on the edge (so the
        result is the same to the last bit), and drops the others. An edge already looked at from
        another start is looked at again."""
        todo = [e for e, key in enumerate(edges) if key not in self._cache and not self._ahead_from(key, induced[e])]
        E, (h, w) = len(edges), induced.shape[1:3]
        targets, weights = np.zeros((E, h, w, 2), np.float32), np.zeros((E, h, w, 2), np.float32)
        self._measure(images, edges, induced, todo, targets, weights, hint, store=self._ahead)

    def targets(self, images, edges, induced, hint=None):
        targets, weights, todo = self._from_cache(edges, induced, self.p.recompute_threshold, self._settled(edges))
        if self._ahead:
            todo = self._take_ahead(edges, induced, todo, targets, weights)
        self._measure(images, edges, induced, todo, targets, weights, hint, store=self._cache)
        return targets, weights

    def remeasure(self, images, edges, induced, reuse_px: float = 0.0):
        """targets() for every edge afresh, each against the second image warped by the
        estimate's induced flow, caching nothing (the final global BA: its estimate is
        already good, and the cache serves the window). reuse_px > 0: an edge whose cached
        measurement was made from an induced flow within reuse_px (mean, BA px) of this one
        keeps it (the window's last look at it, from nearly the same start)."""
        targets, weights, todo = self._from_cache(edges, induced, reuse_px, [False] * len(edges))
        self._measure(images, edges, induced, todo, targets, weights, None, store=None)
        return targets, weights

    def _from_cache(self, edges, induced, threshold: float, settled: list[bool]):
        """Targets and weights with the cached look of every edge that is settled or whose
        induced flow moved less than threshold (mean, BA px) since it; and the other edges'
        indices, still to measure."""
        E = len(edges)
        h, w = induced.shape[1:3]
        targets = np.zeros((E, h, w, 2), np.float32)
        weights = np.zeros((E, h, w, 2), np.float32)
        todo = []
        for e, key in enumerate(edges):
            cached = self._cache.get(key) if threshold > 0 or settled[e] else None
            if cached is not None and (settled[e] or np.abs(cached[0] - induced[e]).mean() < threshold):
                targets[e], weights[e] = cached[1], cached[2]
            else:
                todo.append(e)
        return targets, weights, todo

    def _ahead_from(self, key: tuple[int, int], start: np.ndarray) -> bool:
        """Whether a look taken ahead at edge `key` started from exactly this induced flow."""
        ahead = self._ahead.get(key)
        return ahead is not None and np.array_equal(ahead[0], start)

    def _take_ahead(self, edges, induced, todo, targets, weights) -> list[int]:
        """The looks taken ahead whose start is exactly this estimate's, into targets, weights and
        the cache, an edge with its reverse (measured as a pair); returns the rest of todo. Every
        look taken ahead is used here or dropped."""
        index = {key: e for e, key in enumerate(edges)}

        def same(e):
            return self._ahead_from(edges[e], induced[e])

        rest = []
        for e in todo:
            back = index.get(edges[e][::-1])
            if not (same(e) and (back is None or same(back))):
                rest.append(e)
                continue
            self._cache[edges[e]] = ahead = self._ahead[edges[e]]
            targets[e], weights[e] = ahead[1], ahead[2]
            self.looks_taken += 1
        self._ahead.clear()
        return rest

    def _measure(self, images, edges, induced, todo, targets, weights, hint, store: dict | None) -> None:
        """DIS for the edges `todo` (indices into edges), each with its reverse edge when that
        is in the graph too; fills targets and weights in place and keeps each look in `store`
        (None: nowhere, every look is a later one)."""
        index = {key: e for e, key in enumerate(edges)}
        done = set()
        jobs = []  # (e, back, i, j, start() -> (init_f, init_b), prewarp)
        for e in todo:
            if e in done:
                continue
            i, j = edges[e]
            back = index.get((j, i))
            size = images[i].shape[:2]
            seen = store is None or (i, j) in self._cache
            guess = hint(i, j) if hint is not None and not seen else None
            if guess is not None:
                # a first look at this edge: the estimate may be far off, the chained
                # motion-filter flow is not (DIS from a poor start fails at large motion)
                start = (lambda g=guess: (g, invert_flow(g)))
            else:
                # (upsampled when the job runs: a global BA's hundreds of full-resolution
                # starts, held at once, would take hundreds of MB)
                start = (lambda f=induced[e], b=(induced[back] if back is not None else -induced[e]), size=size:
                         (upsample_flow(f, self.s, size), upsample_flow(b, self.s, size)))
            # A first look runs plain DIS from its start (warping by a start not yet checked
            # does worse); later looks, from the BA's own estimate, measure the residual against
            # the warped image
            jobs.append((e, back, i, j, start, self.p.prewarp and seen))
            done.add(e)
            if back is not None:
                done.add(back)
        for (e, back, i, j, _, _), ((t_f, w_f), (t_b, w_b)) in zip(jobs, self._pairs(images, jobs)):
            targets[e], weights[e] = t_f, w_f
            if store is not None:
                store[(i, j)] = (induced[e].copy(), t_f, w_f)
            if back is not None:
                targets[back], weights[back] = t_b, w_b
                if store is not None:
                    store[(j, i)] = (induced[back].copy(), t_b, w_b)

    def _pairs(self, images, jobs) -> list:
        """_pair of every job, in order: the jobs spread over the threads, or a lone job's two
        directions (the same numbers as one thread: each call is independent of the others)."""
        self.flow_calls += 2 * len(jobs)
        if self._pool is None:
            return [self._pair(images[i], images[j], *start(), pw) for _, _, i, j, start, pw in jobs]
        if len(jobs) == 1:
            _, _, i, j, start, prewarp = jobs[0]
            init_f, init_b = start()
            a, b = images[i], images[j]
            fwd = self._pool.submit(self._flow, a, b, init_f, prewarp)
            bwd = self._pool.submit(self._flow, b, a, init_b, prewarp)
            f, r = fwd.result(), bwd.result()
            red_f = self._pool.submit(self._reduce, a, b, f, r)
            red_b = self._pool.submit(self._reduce, b, a, r, f)
            return [(red_f.result(), red_b.result())]
        return list(self._pool.map(lambda job: self._pair(images[job[2]], images[job[3]], *job[4](), job[5]), jobs))

    def _settled(self, edges) -> list[bool]:
        """Per edge: both ends older than the newest recompute_window keyframes of the graph."""
        if self.p.recompute_window <= 0:
            return [False] * len(edges)
        ids = sorted({k for edge in edges for k in edge})
        oldest_recent = ids[-self.p.recompute_window] if len(ids) >= self.p.recompute_window else ids[0]
        return [max(edge) < oldest_recent for edge in edges]

    def _pair(self, img_i, img_j, init_ij, init_ji, prewarp):
        f = self._flow(img_i, img_j, init_ij, prewarp)
        b = self._flow(img_j, img_i, init_ji, prewarp)
        return self._reduce(img_i, img_j, f, b), self._reduce(img_j, img_i, b, f)

    def _flow(self, img_a, img_b, init_ab, prewarp):
        """DIS flow a->b from an initial flow (never written to: OpenCV's calc overwrites its
        flow argument in place, and callers pass cached flows)."""
        init_ab = np.array(init_ab, dtype=np.float32, copy=True)
        if not prewarp:
            return self._dis().calc(img_a, img_b, init_ab)
        # DIS matches translated 8x8 patches: under the zoom and shear of a large flow it reads
        # the flow short even from the true start; b warped by the initial flow removes most of
        # that deformation, and DIS measures the (small) remainder
        warped = sample_at(img_b, full_grid(*img_a.shape[:2]) + init_ab)
        residual = self._dis(residual=True).calc(img_a, warped, np.zeros_like(init_ab))
        return compose_flows(residual, init_ab)

    def _dis(self, residual: bool = False) -> cv2.DISOpticalFlow:
        preset = (self.p.residual_preset or self.p.preset) if residual else self.p.preset
        dis = getattr(self._local, preset, None)
        if dis is None:
            dis = make_dis(preset)
            setattr(self._local, preset, dis)
        return dis

    def _reduce(self, img_a, img_b, f_ab, f_ba):
        """Confidence of flow a->b (forward-backward and photometric) and its reduction to the BA grid."""
        return flow_pair_on_grid(img_a, img_b, f_ab, f_ba, self.p.fb_sigma, self.p.photo_sigma, self.s)


@lru_cache(maxsize=None)
def _shared_pool(threads: int) -> ThreadPoolExecutor:
    """One pool per thread count for the process: operators come and go with every reset."""
    return ThreadPoolExecutor(threads, thread_name_prefix="dis")
