"""The mapper: optimises what the frontend queued, in three steps so that a caller can hold
the map's lock only while reading and writing it: plan (the graph's new edges, a snapshot
of the window and the priors' stacks), optimise (rounds of update operator -> dense BA,
outside the lock) and apply (write the window back, or drop it when a new session began
meanwhile). It also runs DepthNet for keyframes whose depth track() deferred."""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import torch

from sginit_ros.backend.ba_round import ba_round
from sginit_ros.backend.dba import BAParams, BAReport, induced_flow_of_edges
from sginit_ros.backend.scale import ScaleKeeper, observed_prior_scale, rescaled_steps
from sginit_ros.config import FrontendConfig
from sginit_ros.frontend import covariance
from sginit_ros.frontend.initializers import Initializer
from sginit_ros.frontend.keyframe_graph import KeyframeGraph
from sginit_ros.frontend.map_depth_start import keyframe_depth_start
from sginit_ros.frontend.types import Keyframe
from sginit_ros.geometry.lie import se3_inv, se3_orthonormalize


@dataclass
class MappingJob:
    """A snapshot of the window for one mapping run (taken under the state lock)."""
    warmup: bool
    generation: int
    ids: list[int]
    edges: list[tuple[int, int]]
    rounds: int
    fixed: torch.Tensor
    G: torch.Tensor
    disp: torch.Tensor
    images: dict
    K_ba: torch.Tensor
    prior: torch.Tensor | None
    scale_prior: torch.Tensor | None  # DepthNet's inverse depth per keyframe (NaN: none), for the scale prior
    # DepthNet's own inverse depths (NaN: none) where the map's ratio to them is measured: in a warm-up
    # for the scale prior, in every later run for the scale anchor
    depthnet: torch.Tensor | None = None
    scale_target: float | None = None  # the ratio the scale anchor holds, once it has one
    sets_anchor: bool = False  # the first run on a window free of warm-up keyframes: its ratio becomes the target
    prior_scale: float | None = None  # the result: where the map settled against DepthNet


@dataclass
class MappingResult:
    G: torch.Tensor
    disp: torch.Tensor
    valid_share: float  # confident BA-grid pixels on the newest keyframe's edges
    report: BAReport | None = None  # the last round's (its pose system gives the new keyframes' covariance)


class Mapper:
    def __init__(self, cfg: FrontendConfig, graph: KeyframeGraph, initializer: Initializer, operator,
                 scale: ScaleKeeper, lock: threading.RLock, grid_hw: tuple[int, int]):
        self.cfg, self.graph, self.initializer, self.operator = cfg, graph, initializer, operator
        self.scale, self._lock, self.grid_hw = scale, lock, grid_hw
        self._mapped = threading.Condition(lock)  # notified when a run is written back or fails
        self.failed = False  # a run raised: nothing will clear its backlog (the caller resets)
        self._looked_ahead: dict[tuple[int, int], float | None] = {}  # warm-up edges look_ahead measured: the
        # step factor of their start
        self.ba_params = BAParams(iterations=cfg.ba_iterations, prior_weight=cfg.depth_prior_weight,
                                  scale_weight=cfg.depth_scale_weight, huber_px=cfg.huber_px,
                                  threads=cfg.flow_threads)  # (the update operator's threads are idle during BA)

    @property
    def has_work(self) -> bool:
        """New keyframes, or a complete warm-up."""
        g = self.graph
        return bool(g.pending) and (g.initialized or len(g.active) >= self.cfg.warmup_keyframes)

    @property
    def backlog(self) -> int:
        """Keyframes the mapper has in hand or can take now (a warm-up still being collected: none)."""
        g = self.graph
        return len(g.optimizing) + (len(g.pending) if self.has_work else 0)

    @property
    def work_ahead_due(self) -> bool:
        """A warm-up being collected has keyframes whose DepthNet was deferred or warm-up edges
        not yet looked at (look_ahead)."""
        g = self.graph
        if g.initialized or self.has_work:
            return False
        return self._depth_deferred() or (hasattr(self.operator, "look_ahead") and
                                          any(e not in self._looked_ahead for e in g.warmup_edges()))

    def _depth_deferred(self) -> bool:
        return any(self.graph.keyframes[k].depth_input is not None for k in self.graph.active)

    def wait_for_backlog(self, max_lag: int, timeout: float) -> bool:
        """Under the state lock (released while waiting): until at most max_lag keyframes are in the
        mapper's hands (frontend.max_mapping_lag), a run failed, or timeout. Returns whether it caught up."""
        return max_lag < 0 or self._mapped.wait_for(lambda: self.backlog <= max_lag or self.failed, timeout)

    def notify(self, failed: bool = False) -> None:
        """Under the state lock: a run was written back (or failed)."""
        self.failed = self.failed or failed
        self._mapped.notify_all()

    def next_batch(self) -> list[int]:
        """The pending keyframes the next window round takes: the oldest one, as in line; the warm-up's
        all, and all when more than max_pending_keyframes wait (a mapper that fell behind catches up)."""
        g = self.graph
        return list(g.pending) if not g.initialized or len(g.pending) > self.cfg.max_pending_keyframes \
            else g.pending[:1]

    # ------------------------------------------------------------------ depth priors
    def run_depth_priors(self, K_ba: torch.Tensor) -> None:
        """DepthNet for the queued keyframes whose run track() deferred, outside the state
        lock; each then starts from the priors' depth as it would have in line."""
        g = self.graph
        with self._lock:
            todo = [(k, g.keyframes[k].depth_input, g.generation) for k in g.pending
                    if g.keyframes[k].depth_input is not None]
        for kid, x, generation in todo:
            with self._lock:
                history = g.keyframes_before(kid)
            raw, disp = self.initializer.depth_prior(x, history, self.grid_hw)
            with self._lock:
                if generation == g.generation and g.keyframes[kid].depth_input is not None:
                    self._set_depth_prior(g.keyframes[kid], raw, disp, history, K_ba)  # (else a new session)

    def _set_depth_prior(self, kf: Keyframe, raw: torch.Tensor, disp: torch.Tensor, history: list[Keyframe],
                         K_ba: torch.Tensor) -> None:
        """A deferred DepthNet's result: the keyframe's depth starts as it would have in line."""
        kf.prior_disp, kf.depth_input = raw, None
        kf.disp = keyframe_depth_start(self.cfg.map_depth_start, self.graph.initialized, history, kf.G, raw, disp, K_ba)
        if self.cfg.depth_prior_weight > 0:
            kf.disp_prior = disp.clone()

    def look_ahead(self, K_ba: torch.Tensor) -> None:
        """While a warm-up is collected: the first looks of its first round at the edges among the
        keyframes so far, from the start their poses and depths induce now, taken ahead by the
        operator (run_depth_priors first). The round takes each whose start is still exactly the
        same, so the warm-up's result does not change, and the optimisation the frames arriving
        meanwhile wait for is shorter. With frontend.warmup_depth_scale the start has the steps
        searched so far rescaled by their median factor (an edge is looked at again when it moves):
        where that is the warm-up's factor, the looks are its round's."""
        g = self.graph
        with self._lock:
            # (a DepthNet still deferred was queued after run_depth_priors: the next call)
            if g.initialized or self.has_work or self._depth_deferred() or not hasattr(self.operator, "look_ahead"):
                return
            kfs, generation = [g.keyframes[k] for k in g.active], g.generation
            warmup_edges = g.warmup_edges()
        # (outside the lock: until the warm-up's BA, which waits for this, nothing here changes)
        factor = self.scale.warmup_factor(kfs, K_ba, self.cfg.ba_downsample) if self.cfg.warmup_depth_scale else None
        start = dict(zip((kf.id for kf in kfs), rescaled_steps(kfs, factor) if factor is not None else
                         [kf.G for kf in kfs]))
        edges = [e for e in warmup_edges if e not in self._looked_ahead or self._looked_ahead[e] != factor]
        if not edges:
            return
        ids = sorted({k for e in edges for k in e})
        G = torch.stack([start[k] for k in ids])
        disp = torch.stack([g.keyframes[k].disp for k in ids])
        images = {k: g.keyframes[k].image for k in ids}
        pos = {k: n for n, k in enumerate(ids)}
        induced = induced_flow_of_edges(G, disp, K_ba, torch.tensor([pos[i] for i, _ in edges]),
                                        torch.tensor([pos[j] for _, j in edges]))
        hint = None if self.initializer.induces_edge_flow else self.graph.chain_flow
        self.operator.look_ahead(images, edges, induced, hint)
        with self._lock:
            if generation != g.generation:
                self._looked_ahead.clear()  # (a new session meanwhile: its ids are new)
            else:
                self._looked_ahead.update(dict.fromkeys(edges, factor))

    # ------------------------------------------------------------------ plan / optimise / apply
    def plan(self, K_ba: torch.Tensor) -> MappingJob | None:
        """Under the state lock: the graph changes the pending keyframes bring (warm-up
        graph, or their edges and the window's retirements) and a snapshot of the window."""
        if not self.has_work:
            return None
        g = self.graph
        pending = self.next_batch()
        for kid in pending:  # (queued after run_depth_priors: rare, so run here, in the lock)
            kf = g.keyframes[kid]
            if kf.depth_input is not None:
                history = g.keyframes_before(kid)
                self._set_depth_prior(kf, *self.initializer.depth_prior(kf.depth_input, history, self.grid_hw),
                                      history, K_ba)
        g.pending = g.pending[len(pending):]  # (newer ones wait outside the window, as if not yet made)
        g.optimizing = list(pending)  # (not optimised until apply: the tracker keeps to the newest mapped one)
        warmup = not g.initialized
        if warmup:
            if self.cfg.warmup_depth_scale:
                self.scale.warmup_poses_to_depth_scale([g.keyframes[k] for k in g.active], K_ba,
                                                       self.cfg.ba_downsample)
            g.connect_warmup()
        else:
            g.connect_new(pending)
        ids = [k for k in g.active if k not in g.pending]
        pos = {k: n for n, k in enumerate(ids)}
        edges = [(i, j) for i, j in g.edges if i in pos and j in pos]
        # The two oldest poses stay fixed: they set the gauge and carry the scale forward
        # (the warm-up fixes only the first).
        fixed_ids = {ids[0]} if warmup else set(ids[:2])
        sets_anchor = self.scale.sets_anchor(ids, warmup)
        return MappingJob(
            warmup=warmup, generation=g.generation, ids=ids, edges=edges,
            rounds=self.cfg.init_iterations if warmup else self.cfg.update_iterations,
            fixed=torch.tensor([k in fixed_ids for k in ids]),
            G=torch.stack([g.keyframes[k].G for k in ids]), disp=torch.stack([g.keyframes[k].disp for k in ids]),
            images={k: g.keyframes[k].image for k in ids}, K_ba=K_ba, prior=self._prior_stack(ids),
            scale_prior=self._scale_prior_stack(ids), depthnet=self._depthnet_stack(ids, warmup, sets_anchor),
            scale_target=None if warmup else self.scale.anchor_scale, sets_anchor=sets_anchor)

    def optimize(self, job: MappingJob) -> MappingResult:
        """Rounds of (update operator -> dense BA) over the job's window, outside the state lock."""
        ids, edges = job.ids, job.edges
        G, disp = job.G, job.disp
        if not edges:
            return MappingResult(G, disp, 0.0)
        pos = {k: n for n, k in enumerate(ids)}
        ii = torch.tensor([pos[i] for i, _ in edges])
        jj = torch.tensor([pos[j] for _, j in edges])
        new_edges = [n for n, (i, j) in enumerate(edges) if ids[-1] in (i, j)]
        valid_share, report = 0.0, None
        # A new edge's DIS starts from the chained motion-filter flow, unless the priors gave
        # the keyframe its pose: then from the flow that pose and the depth induce (paper III-B).
        hint = None if self.initializer.induces_edge_flow else self.graph.chain_flow
        for _ in range(job.rounds):
            G, disp, tw, report = ba_round(G, disp, job.K_ba, ii, jj,
                                      lambda induced: self.operator.targets(job.images, edges, induced, hint),
                                      job.fixed, self.ba_params, job.prior, job.scale_prior)
            if new_edges:
                valid_share = float((tw[new_edges, ..., 0] > 0.1).double().mean())
        if job.depthnet is not None:
            observed = job.prior_scale = observed_prior_scale(job.depthnet, G, disp, tw, ii, jj, job.K_ba)
            G, disp = self.scale.anchor(G, disp, observed, job.scale_target)
        return MappingResult(G, disp, valid_share, report)

    def apply(self, job: MappingJob, result: MappingResult) -> str:
        """Under the state lock: write the optimised window back. Keyframes the frontend
        added meanwhile keep their pose relative to the newest optimised one. Returns what
        happened: "stale" (a new session began meanwhile: nothing written), "initialized"
        (the warm-up), "lost" (too few confident pixels: the caller starts a new session)
        or "mapped"."""
        g = self.graph
        if job.generation != g.generation:
            return "stale"
        g.optimizing = []
        G, disp = result.G, result.disp
        newest = g.keyframes[job.ids[-1]]
        correction = se3_inv(job.G[-1]) @ G[-1]
        for n, k in enumerate(job.ids):
            g.keyframes[k].G = G[n]
            g.keyframes[k].disp = disp[n]
        for k in g.active:
            if k > newest.id:
                g.keyframes[k].G = se3_orthonormalize(g.keyframes[k].G @ correction)
        self._assign_covariances(job, result)
        if job.sets_anchor:
            self.scale.anchor_scale = job.prior_scale
        if job.warmup:
            g.initialized = True
            self.scale.warmup_prior_scale, self.scale.warmup_last_id = job.prior_scale, job.ids[-1]
            return "initialized"
        if result.valid_share < self.cfg.min_valid_fraction:
            return "lost"
        g.remove_redundant(job.K_ba)
        return "mapped"

    def _assign_covariances(self, job: MappingJob, result: MappingResult) -> None:
        """The keyframes optimised for the first time get their covariance (frontend/covariance.py):
        their predecessor's, plus their own relative one from the window's information, plus the
        step's heading drift, and the scale walk one step on (the step's own scale drift is in
        cov_step, which the twist takes)."""
        g, cfg = self.graph, self.cfg
        info = result.report.pose_information if result.report is not None else None
        slot = {int(n): m for m, n in enumerate(result.report.free)} if info is not None else {}
        prev = None  # (cov_world, scale_walk, T) of the keyframe before
        for n, k in enumerate(job.ids):
            kf = g.keyframes[k]
            T = g.world_pose(kf)
            if kf.cov_world is None:
                rel = covariance.block_covariance(info, slot[n], cfg.covariance_flow_sigma_px) if n in slot \
                    else np.zeros((6, 6))  # (a gauge pose: the map is defined from it)
                own = covariance.camera_to_world(T, rel)
                # (cov_world last: the tracking thread reads the rest once it is set)
                if prev is None:
                    kf.scale_walk, kf.cov_step = covariance.ScaleWalk(), own
                    kf.cov_world = own
                else:
                    own = own + covariance.step_heading_covariance(prev[2], T, cfg.covariance_heading_sigma)
                    sigma = covariance.step_scale_sigma(prev[2], T, cfg.covariance_scale_sigma,
                                                        cfg.covariance_scale_turn_sigma)
                    kf.scale_walk = prev[1].after_step(prev[2][:3, 3], sigma)
                    kf.cov_step = own + covariance.step_scale_covariance(prev[2][:3, 3], T[:3, 3], sigma)
                    kf.cov_world = own + prev[0]
            prev = (kf.cov_world, kf.scale_walk, T)

    # ------------------------------------------------------------------ the priors' stacks
    def _prior_stack(self, ids: list[int]) -> torch.Tensor | None:
        """(N, h, w) prior inverse depths of the window, NaN (no pull) where a keyframe has none."""
        if self.cfg.depth_prior_weight <= 0:
            return None
        return self._nan_filled_stack([self.graph.keyframes[k].disp_prior for k in ids])

    def _scale_prior_stack(self, ids: list[int]) -> torch.Tensor | None:
        """(N, h, w) DepthNet's own inverse depths of the window times the ratio the warm-up settled
        at (NaN where a keyframe has none): the scale prior's targets. None before the warm-up has
        set that ratio (the first flows set the map's scale)."""
        if self.cfg.depth_scale_weight <= 0 or self.scale.warmup_prior_scale is None:
            return None
        return self._nan_filled_stack([self.graph.keyframes[k].prior_disp for k in ids],
                                      self.scale.warmup_prior_scale)

    def _depthnet_stack(self, ids: list[int], warmup: bool, sets_anchor: bool) -> torch.Tensor | None:
        """DepthNet's own inverse depths of the window where a run measures the map against them:
        a warm-up's for the scale prior or the anchor's ratio, a later run's for the scale anchor."""
        wanted = (self.cfg.depth_scale_weight > 0 or sets_anchor) if warmup else self.scale.anchor_gain > 0
        return self._nan_filled_stack([self.graph.keyframes[k].prior_disp for k in ids]) if wanted else None

    def _nan_filled_stack(self, maps: list, scale: float = 1.0) -> torch.Tensor | None:
        """(N, h, w) float64 stack of per-keyframe maps times `scale`, NaN (no pull) where a keyframe
        has none; None when none has one."""
        if all(m is None for m in maps):
            return None
        none = torch.full(self.grid_hw, float("nan"), dtype=torch.float64)
        return torch.stack([none if m is None else scale * m.double() for m in maps])
