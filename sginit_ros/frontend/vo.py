"""`VisualOdometry`: the facade every driver (batch CLI, ROS node, bag replay) uses.

track(frame) -> TrackResult for every frame; finish() -> Trajectory; reset().
Inside: motion filter -> keyframe? -> warm-up initialisation or a sliding-window
round of (update operator -> dense BA). Non-keyframes get a motion-only pose
relative to their keyframe, and are interpolated between the refined keyframes
in the final trajectory. No ROS imports.

With background_mapping=True, track() stops after the motion filter (the
"frontend" half: a pose for the frame, new keyframes queued) and map_pending(),
called from another thread, runs the window optimisation over everything queued
(DROID's frontend/backend split): a live caller's latency no longer includes the
BA, and a mapper that falls behind optimises several new keyframes in one round.
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from enum import Enum

import cv2
import numpy as np
import torch

from sginit_ros.allocator import reuse_freed_memory
from sginit_ros.config import FrontendConfig
from sginit_ros.data.frame import Frame, resize_frame
from sginit_ros.frontend.dba import BAParams, ScalePrior, dense_ba, log_depth_information
from sginit_ros.frontend.dis_operator import (DisFlowOperator, DisParams, compose_flows, invert_flow, make_dis,
                                              photometric_check, pool_to_grid, upsample_flow)
from sginit_ros.frontend.initializers import DefaultInit, Initializer
from sginit_ros.frontend.two_view import relative_pose_from_flow
from sginit_ros.geometry.camera import scale_intrinsics
from sginit_ros.geometry.lie import se3_interpolate, se3_inv, se3_orthonormalize
from sginit_ros.geometry.projective import frame_distance, induced_flow, pixel_grid, project_edges

# Step-length factors the warm-up tries against the depth prior (geometric, 0.25x to 4x).
STEP_SEARCH_FACTORS = np.geomspace(0.25, 4.0, 33)


class Status(str, Enum):
    INITIALIZING = "initializing"
    TRACKING = "tracking"
    LOST = "lost"


@dataclass
class TrackResult:
    index: int
    stamp_ns: int
    T_world_cam: np.ndarray  # 4x4, the current estimate for this frame
    is_keyframe: bool
    status: Status
    inv_depth: np.ndarray | None = None  # BA-grid inverse depth of a new keyframe
    notes: list[str] = field(default_factory=list)


@dataclass
class Trajectory:
    stamps_ns: np.ndarray  # (N,)
    T_world_cam: np.ndarray  # (N, 4, 4)
    is_keyframe: np.ndarray  # (N,) bool
    indices: np.ndarray  # (N,) frame indices


@dataclass
class Keyframe:
    id: int
    frame_index: int
    stamp_ns: int
    image: np.ndarray | None  # grey working-resolution image (dropped when retired)
    G: torch.Tensor  # world->camera (map frame of its session)
    disp: torch.Tensor | None  # (h, w) BA-grid inverse depth (None once retired, unless kept)
    session: int
    flow_from_prev: np.ndarray | None = None  # motion-filter flow from the previous keyframe (full res)
    disp_prior: torch.Tensor | None = None  # the priors' inverse depth in the map's scale, for the DBA's prior residual
    prior_disp: torch.Tensor | None = None  # DepthNet's own inverse depth (priors' scale)
    prior_step: float | None = None  # PoseNet's step from the previous keyframe (priors' scale)
    depth_input: torch.Tensor | None = None  # DepthNet's input, until the mapper runs it (background mode)


@dataclass
class _FrameRecord:
    index: int
    stamp_ns: int
    keyframe_id: int  # its own id for keyframes, else the reference keyframe
    is_keyframe: bool
    T_kf_cam: np.ndarray  # pose relative to the reference keyframe (identity for keyframes)


@dataclass
class _MappingJob:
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
    prior: torch.Tensor | None
    scale_prior: torch.Tensor | None  # DepthNet's inverse depth per keyframe (NaN: none), for the scale prior
    # DepthNet's own inverse depths (NaN: none) where the map's ratio to them is measured: in a warm-up
    # for the scale prior, in every later run for the scale anchor
    depthnet: torch.Tensor | None = None
    scale_target: float | None = None  # the ratio the scale anchor holds, once it has one
    sets_anchor: bool = False  # the first run on a window free of warm-up keyframes: its ratio becomes the target
    prior_scale: float | None = None  # the result: where the map settled against DepthNet


def motion_filter_preset(cfg: FrontendConfig, initializer) -> str:
    """The motion filter's DIS preset: the configured one, or for "auto" the initializer's
    (SG-Init's medium, whose first flows start from the priors; else ultrafast)."""
    if cfg.motion_filter_preset != "auto":
        return cfg.motion_filter_preset
    return getattr(initializer, "motion_filter_preset", "ultrafast")


def scale_anchor_gain(cfg: FrontendConfig, initializer) -> float:
    """The scale anchor's gain: the configured one, or for -1 (auto) the initializer's."""
    if cfg.scale_anchor_gain >= 0:
        return cfg.scale_anchor_gain
    return getattr(initializer, "scale_anchor_gain", 0.0)


def _band_pairs(count: int, radius: int) -> list[tuple[int, int]]:
    """Index pairs (n, m), n != m, at most radius apart, in row order: the warm-up's and the
    global BA's graph over `count` keyframes."""
    return [(n, m) for n in range(count) for m in range(max(0, n - radius), min(count, n + radius + 1)) if m != n]


def _path_length(G: torch.Tensor) -> float:
    """Length of the path through the camera centres of world->camera poses (N, 4, 4)."""
    centres = -(G[:, :3, :3].transpose(1, 2) @ G[:, :3, 3:])[..., 0]
    return float(torch.linalg.norm(centres[1:] - centres[:-1], dim=1).sum())


def _scaled_about_first(G: torch.Tensor, disp: torch.Tensor, s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The same map s times larger about the first camera's centre c0: every camera keeps its
    rotation, t_k -> s t_k + (s - 1) R_k c0, inverse depth -> disp / s (the flows are unchanged)."""
    c0 = -(G[0, :3, :3].T @ G[0, :3, 3])
    G = G.clone()
    G[:, :3, 3] = s * G[:, :3, 3] + (s - 1) * (G[:, :3, :3] @ c0)
    return G, disp / s


class VisualOdometry:
    def __init__(self, cfg: FrontendConfig | None = None, initializer: Initializer | None = None,
                 operator=None, background_mapping: bool = False, keep_retired_depth: bool = True):
        self.cfg = cfg or FrontendConfig()
        reuse_freed_memory()  # the BA's MB-sized tensors, without a page fault per page per step
        self.background_mapping = background_mapping
        # False (vo_node): a keyframe leaving the window keeps its pose only. Its depth (7.7 kB at
        # 192x640, ~120 MB an hour live) is needed only for keyframes.npz and the final global BA.
        self.keep_retired_depth = keep_retired_depth
        self._lock = threading.RLock()  # the map state, between track() and map_pending()
        self._map_lock = threading.Lock()  # one mapping run at a time
        self.initializer = initializer or DefaultInit()
        self.size = (self.cfg.image_height, self.cfg.image_width)
        self.s = self.cfg.ba_downsample
        self.grid_hw = (self.size[0] // self.s, self.size[1] // self.s)
        self._operator_arg = operator
        self.ba_params = BAParams(iterations=self.cfg.ba_iterations, prior_weight=self.cfg.depth_prior_weight,
                                  scale_weight=self.cfg.depth_scale_weight, huber_px=self.cfg.huber_px)
        self.motion_filter_preset = motion_filter_preset(self.cfg, self.initializer)
        self.motion_dis = make_dis(self.motion_filter_preset)
        self.scale_anchor_gain = scale_anchor_gain(self.cfg, self.initializer)
        self.reset()

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget everything (a new recording or camera)."""
        with self._lock:
            self._reset_state()

    def _reset_state(self) -> None:
        self.operator = self._operator_arg or DisFlowOperator(
            self.s, DisParams(self.cfg.flow_preset, self.cfg.fb_sigma, self.cfg.photo_sigma, self.cfg.flow_recompute_px,
                               self.cfg.flow_recompute_window, self.cfg.flow_prewarp, self.cfg.flow_threads or 2))
        self.keyframes: dict[int, Keyframe] = {}
        self.active: list[int] = []
        self.edges: list[tuple[int, int]] = []
        self.records: list[_FrameRecord] = []
        self.session_anchor: dict[int, np.ndarray] = {0: np.eye(4)}  # T_world_map per session
        self.session = 0
        self.initialized = False
        self.K_full = None
        self.K_ba = None
        self._next_id = 0
        self.lost_count = 0
        self.removed_keyframes = 0
        self.warmup_scale_factor: float | None = None  # what _warmup_poses_to_depth_scale applied
        self._warmup_prior_scale: float | None = None  # map per DepthNet inverse depth after the warm-up
        self._anchor_scale: float | None = None  # the ratio the scale anchor holds
        self._warmup_last_id = -1  # the newest keyframe of the warm-up
        self._last_pose = np.eye(4)
        self._mf_flow, self._mf_count = None, 0
        self._just_lost = False
        self._pending: list[int] = []  # keyframes the mapper has not optimised yet
        self._retired_with_image: deque[int] = deque()  # oldest first (final global BA only)
        # bumped by every reset and new session: a mapping run planned before is void
        self._generation = getattr(self, "_generation", -1) + 1
        if hasattr(self.initializer, "reset"):
            self.initializer.reset()

    def track(self, frame: Frame) -> TrackResult:
        """The frame's pose. A new keyframe is optimised before returning unless
        background_mapping is set (then map_pending() does it)."""
        with self._lock:
            result, kf = self._track_frame(frame)
        if kf is None or self.background_mapping:
            return result
        self.map_pending()
        with self._lock:
            return self._result(frame, kf, result.notes)

    @property
    def has_pending(self) -> bool:
        """Whether map_pending() has work (new keyframes, or a complete warm-up)."""
        return bool(self._pending) and (self.initialized or len(self.active) >= self.cfg.warmup_keyframes)

    def map_pending(self) -> bool:
        """Optimise what track() queued: the warm-up once it is complete, else one window
        round over all new keyframes. Safe to call from another thread; returns whether
        an optimisation ran."""
        with self._map_lock:
            self._run_depth_priors()
            with self._lock:
                job = self._plan_mapping()
            if job is None:
                return False
            G, disp, share = self._optimize(job)
            with self._lock:
                self._apply_mapping(job, G, disp, share)
            return True

    def _track_frame(self, frame: Frame) -> tuple[TrackResult, Keyframe | None]:
        """The frontend half of track(): motion filter, keyframe decision, the frame's
        pose; returns the result and the new keyframe (None for a non-keyframe)."""
        frame = resize_frame(frame, self.size)
        K = frame.K
        notes: list[str] = []
        if self.K_full is not None and not np.allclose(K, self.K_full, rtol=1e-3, atol=1e-3):
            notes.append("intrinsics changed: new map session")
            self._new_session()
        if self.K_full is None or notes:
            self.K_full = K
            Kb = scale_intrinsics(K, self.size, self.grid_hw)
            self.K_ba = torch.tensor([Kb[0, 0], Kb[1, 1], Kb[0, 2], Kb[1, 2]], dtype=torch.float64)
        image = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        image = np.ascontiguousarray(image)
        if hasattr(self.initializer, "observe"):
            self.initializer.observe(frame.image)  # SG-Init chains PoseNet over every frame

        if not self.active:
            kf = self._add_keyframe(frame, image)
            return self._result(frame, kf, notes), kf
        last = self.keyframes[self.active[-1]]
        # DIS from zero saturates at large motion (lessons): start from the flow to the
        # previous frame, extrapolated at constant velocity, so the motion filter keeps up.
        init = None
        if self._mf_flow is not None:
            n = self._mf_count
            init = np.ascontiguousarray(self._mf_flow * ((n + 1) / n), dtype=np.float32)
        elif hasattr(self.initializer, "flow_guess") and (self.initialized or (
                self.cfg.warmup_flow_guess and last.prior_disp is not None)):
            # the priors' motion and depth give the first frame after a keyframe a start
            # too, so large motion is not under-read by DIS from zero
            guess = self.initializer.flow_guess(last, [self.keyframes[k] for k in self.active], self.K_ba)
            if guess is not None:
                init = np.ascontiguousarray(upsample_flow(guess, self.s, image.shape[:2]), dtype=np.float32)
        # (a fresh one: OpenCV's DIS object keeps state between calls without an initial flow)
        dis = self.motion_dis if init is not None else make_dis(self.motion_filter_preset)
        flow = dis.calc(last.image, image, init)
        self._mf_flow, self._mf_count = flow, self._mf_count + 1
        motion = float(np.hypot(flow[..., 0], flow[..., 1]).mean()) / self.s
        # A flow that no longer explains the image means the motion outgrew what DIS can
        # measure from here: that frame needs a keyframe too.
        check = photometric_check(last.image, image, flow)
        lost_flow = float(np.median(check[1])) > self.cfg.keyframe_photo_error
        # DIS also under-reads large motion in plain images; a moving camera gets a keyframe
        # at least every max_keyframe_gap frames (a static one never does).
        overdue = (self._mf_count >= self.cfg.max_keyframe_gap
                   and motion > 0.25 * self.cfg.motion_threshold)
        is_keyframe = motion >= self.cfg.motion_threshold or lost_flow or overdue
        if self.initialized and self._mf_count < self.cfg.min_keyframe_gap:
            is_keyframe = False  # a keyframe-rate cap: wider baselines for slow platforms (docs/RESULTS.md)
        if not is_keyframe:
            T_kf_cam = self._frame_pose(last, image, flow, check)
            self.records.append(_FrameRecord(frame.index, frame.stamp_ns, last.id, False, T_kf_cam))
            pose = self._world_pose(last) @ T_kf_cam
            self._last_pose = pose
            return TrackResult(frame.index, frame.stamp_ns, pose, False, self._status(notes), notes=notes), None
        # (with background mapping the new keyframe is not optimised before its pose is
        # published: that pose comes from the motion filter, like a non-keyframe's)
        pose = self._world_pose(last) @ self._frame_pose(last, image, flow, check) if self.background_mapping \
            else None
        kf = self._add_keyframe(frame, image, flow, check)
        if pose is None:  # (track() optimises it and then builds the result)
            return TrackResult(frame.index, frame.stamp_ns, self._world_pose(kf), True, Status.INITIALIZING,
                               notes=notes), kf
        self._last_pose = pose
        return TrackResult(frame.index, frame.stamp_ns, pose, True, self._status(notes), kf.disp.numpy().astype(
            np.float32), notes), kf

    def _frame_pose(self, last: Keyframe, image, flow, check) -> np.ndarray:
        """T_last_cam of a frame from the motion filter's flow against keyframe `last`. When
        `last` still waits for the mapper, its depth is only an initial guess: the pose is
        then taken against the newest optimised keyframe, through the chained flow."""
        if not self.initialized:
            return np.eye(4)
        ref = last
        if last.id in self._pending:
            mapped = self._mapped_ids()
            chain = self._chain_flow(mapped[-1], last.id) if mapped else None
            if chain is not None:
                ref = self.keyframes[mapped[-1]]
                check = photometric_check(ref.image, image, compose_flows(chain, flow))
        T_ref_cam = self._motion_only(ref, *check)
        return T_ref_cam if ref is last else (last.G @ se3_inv(ref.G)).numpy() @ T_ref_cam

    def finish(self) -> Trajectory:
        """Every frame's pose: keyframes refined, non-keyframes interpolated between them
        (what background mapping has not optimised yet is optimised first)."""
        self.map_pending()
        with self._lock:
            return self._trajectory()

    def _trajectory(self) -> Trajectory:
        # The next keyframe of every record, in one backward pass.
        next_kf: list[Keyframe | None] = [None] * len(self.records)
        upcoming = None
        for n in range(len(self.records) - 1, -1, -1):
            next_kf[n] = upcoming
            if self.records[n].is_keyframe:
                upcoming = self.keyframes[self.records[n].keyframe_id]
        poses = []
        for r, nkf in zip(self.records, next_kf):
            ref = self.keyframes[r.keyframe_id]
            T = self._world_pose(ref)
            if not r.is_keyframe:
                if nkf is not None and nkf.session == ref.session and nkf.stamp_ns > ref.stamp_ns:
                    a = (r.stamp_ns - ref.stamp_ns) / (nkf.stamp_ns - ref.stamp_ns)
                    T = se3_interpolate(torch.from_numpy(T), torch.from_numpy(self._world_pose(nkf)),
                                        float(a)).numpy()
                else:
                    T = T @ r.T_kf_cam
            poses.append(T)
        return Trajectory(np.array([r.stamp_ns for r in self.records], dtype=np.int64),
                          np.stack(poses) if poses else np.zeros((0, 4, 4)),
                          np.array([r.is_keyframe for r in self.records], dtype=bool),
                          np.array([r.index for r in self.records], dtype=np.int64))

    def refine_globally(self, log=None):
        """DROID-style final global BA over the current session's newest keyframes
        (frontend.global_ba_keyframes): a denser graph than the window's (every pair up to
        global_ba_edge_radius apart), each edge's flow measured afresh by the update operator
        from the window's estimate, global_ba_rounds times, the oldest pose fixed and the
        path length kept. The extra edges tie each step's length to more than one neighbour, which
        the window's chain cannot (kitti_seq_a ATE-dagger 0.074 -> 0.04 m; docs/RESULTS.md).
        Needs frontend.final_global_ba (retired keyframes keep their image then); returns the
        last round's BAReport, or None when there is nothing to refine. log(str): told of each
        round (a refinement over 200 keyframes takes about a minute on 2 cores)."""
        if not self.cfg.final_global_ba:
            return None
        self.map_pending()
        with self._lock:
            ids = sorted(k for k, kf in self.keyframes.items()
                         if kf.session == self.session and kf.disp is not None and kf.image is not None)
            ids = ids[-self.cfg.global_ba_keyframes:]
            if not self.initialized or len(ids) < 3:
                if log:
                    log(f"final global BA: skipped, the map is not initialised ({len(ids)} keyframes)")
                return None
            pairs = _band_pairs(len(ids), self.cfg.global_ba_edge_radius)
            edges = [(ids[n], ids[m]) for n, m in pairs]
            ii, jj = torch.tensor([n for n, _ in pairs]), torch.tensor([m for _, m in pairs])
            images = {k: self.keyframes[k].image for k in ids}
            G = torch.stack([self.keyframes[k].G for k in ids]).double()
            disp = torch.stack([self.keyframes[k].disp for k in ids]).double()
            # Only the oldest pose is fixed: a second fixed one would impose the warm-up's first step
            # length on the whole graph (default on fast seeds 1/3: ATE-dagger 0.75/0.48% -> 1.34/1.43%
            # with it, 0.28/0.21% without). The damping holds the scale; the path length is restored after
            # the last round.
            fixed = torch.zeros(len(ids), dtype=torch.bool)
            fixed[0] = True
            length_before = _path_length(G)
            # DROID's backend damping (lm 1e-5, ep 1e-2): the window's ep 0.1 crawls along the weak
            # scale-drift direction of a long graph
            params = BAParams(iterations=self.cfg.global_ba_iterations, lm=1e-5, ep=1e-2, prior_weight=0.0,
                              huber_px=self.cfg.huber_px)
            grid = pixel_grid(*self.grid_hw)
            report = None
            for n_round in range(self.cfg.global_ba_rounds):
                if log:
                    log(f"final global BA: round {n_round + 1}/{self.cfg.global_ba_rounds}, {len(ids)} keyframes, "
                        f"{len(edges)} edges")
                # round 1 may keep the window's last look at an edge; later rounds start from a
                # better estimate than any look the window took
                reuse_px = self.cfg.global_ba_reuse_px if n_round == 0 else 0.0
                G, disp, _, report = self._round(G, disp, ii, jj, grid, self._global_measure(images, edges, reuse_px),
                                                 fixed, params)
            G, disp = _scaled_about_first(G, disp, length_before / max(_path_length(G), 1e-12))
            for n, k in enumerate(ids):
                kf = self.keyframes[k]
                kf.G = G[n].clone()
                kf.disp = disp[n].to(kf.disp.dtype, copy=True)
            return report

    def _global_measure(self, images, edges, reuse_px: float):
        remeasure = getattr(self.operator, "remeasure", None)
        if remeasure is None:  # an operator without it: its targets() (with its own cache)
            return lambda induced: self.operator.targets(images, edges, induced)
        return lambda induced: remeasure(images, edges, induced, reuse_px)

    def keyframe_history(self, last: int | None = None) -> list[tuple[int, np.ndarray]]:
        """(stamp_ns, current refined T_world_cam) of the newest `last` keyframes, oldest first."""
        with self._lock:
            kfs = list(self.keyframes.values())  # (ids ascend: insertion order)
            if last is not None:
                kfs = kfs[-last:] if last > 0 else []
            if not kfs:
                return []
            # one batched inverse: per keyframe it held the lock for ~27 ms at 939 keyframes
            T_map_cam = se3_inv(torch.stack([kf.G for kf in kfs])).numpy()
            anchors = np.stack([self.session_anchor[kf.session] for kf in kfs])
            return list(zip((kf.stamp_ns for kf in kfs), anchors @ T_map_cam))

    def newest_mapped_keyframe(self) -> tuple[int, np.ndarray] | None:
        """(stamp_ns, BA-grid inverse depth) of the newest keyframe the mapper has optimised."""
        with self._lock:
            if not self.initialized:
                return None
            mapped = self._mapped_ids()
            if not mapped:
                return None
            kf = self.keyframes[mapped[-1]]
            return kf.stamp_ns, kf.disp.numpy().astype(np.float32)

    @property
    def keyframe_count(self) -> int:
        return len(self.keyframes)

    def keyframe_depths(self) -> dict[int, np.ndarray]:
        """Frame index -> BA-grid inverse depth of every keyframe (float32; retired ones only
        with keep_retired_depth)."""
        out = {}
        for kf in self.keyframes.values():
            if kf.disp is not None:
                out[kf.frame_index] = kf.disp.numpy().astype(np.float32)
        return out

    # ------------------------------------------------------------------ internals
    def _world_pose(self, kf: Keyframe) -> np.ndarray:
        return self.session_anchor[kf.session] @ se3_inv(kf.G).numpy()

    def _mapped_ids(self) -> list[int]:
        """The active keyframes the mapper has optimised, oldest first (pending ones are newer)."""
        return [k for k in self.active if k not in self._pending]

    def _status(self, notes: list[str]) -> Status:
        if self._just_lost:  # (reported once, on the first result after the loss)
            self._just_lost = False
            notes.append("tracking lost: re-initialising a new map session at the last pose")
            return Status.LOST
        return Status.TRACKING if self.initialized else Status.INITIALIZING

    def _result(self, frame, kf: Keyframe, notes) -> TrackResult:
        pose = self._world_pose(kf)
        self._last_pose = pose
        return TrackResult(frame.index, frame.stamp_ns, pose, True, self._status(notes),
                           kf.disp.numpy().astype(np.float32), notes)

    def _add_keyframe(self, frame: Frame, image: np.ndarray, flow_from_prev: np.ndarray | None = None,
                      check=None) -> Keyframe:
        """check: the motion filter's photometric_check of flow_from_prev, when there is one."""
        history = [self.keyframes[i] for i in self.active]
        if self.background_mapping and getattr(self.initializer, "defers_depth", False):
            # DepthNet (~50 ms at 192x640 on 2 cores) runs on the mapper: the keyframe waits
            # for it there anyway, and frames keep their latency
            init = self.initializer.keyframe(image, history, self.grid_hw, self.initialized, defer_depth=True)
        else:
            init = self.initializer.keyframe(image, history, self.grid_hw, self.initialized)
        G = init.G
        gives_pose = getattr(self.initializer, "provides_pose", False)
        if history and check is not None:
            if init.prior_step is not None and self.cfg.two_view_rotation:  # (only PoseNet gives a step)
                G = self._two_view_rotation(history[-1], check, G)  # PoseNet's translation, two-view rotation
            elif self.cfg.two_view_guess and not gives_pose:
                G = self._two_view_guess(history, check, G)
        kf = Keyframe(self._next_id, frame.index, frame.stamp_ns, image, G, init.disp, self.session, flow_from_prev,
                      prior_disp=init.prior_disp, prior_step=init.prior_step, depth_input=init.depth_input)
        if self.cfg.depth_prior_weight > 0 and init.prior_disp is not None:
            kf.disp_prior = init.disp.clone()
        self._next_id += 1
        self.keyframes[kf.id] = kf
        self.active.append(kf.id)
        self.records.append(_FrameRecord(frame.index, frame.stamp_ns, kf.id, True, np.eye(4)))
        self._pending.append(kf.id)
        self._mf_flow, self._mf_count = None, 0  # the motion filter restarts from the new keyframe
        return kf

    def _new_session(self) -> None:
        """Start a new map anchored at the last pose (after loss or a camera change)."""
        for kid in self.active:
            self._retire(kid)
        self.session += 1
        self.session_anchor[self.session] = self._last_pose.copy()
        self.active, self.edges = [], []
        self._pending = []
        self._generation += 1
        self.initialized = False
        self._warmup_prior_scale, self._anchor_scale = None, None

    def _retire(self, kid: int) -> None:
        """Bounded memory: a keyframe leaving the window keeps its pose and a float32 copy of
        its depth only (in the window they are views of the stacked BA tensors, whose whole
        storage a view keeps alive: ~0.4 MB per retired keyframe before). With the final
        global BA on, the newest global_ba_keyframes also keep their image (123 kB at 192x640)."""
        kf = self.keyframes[kid]
        kf.flow_from_prev = kf.disp_prior = kf.prior_disp = kf.depth_input = None
        for_global_ba = self.cfg.final_global_ba and self.keep_retired_depth  # (it needs both)
        if not for_global_ba:
            kf.image = None
        kf.G = kf.G.clone()
        kf.disp = kf.disp.to(torch.float32, copy=True) if self.keep_retired_depth else None
        if not for_global_ba:
            self.operator.forget(kid)
            return
        # only the images (and the operator's last looks at the edges, ~46 kB each at 192x640)
        # the global BA can still reach
        self._retired_with_image.append(kid)
        while len(self._retired_with_image) > self.cfg.global_ba_keyframes:
            old_id = self._retired_with_image.popleft()
            self.operator.forget(old_id)
            old = self.keyframes.get(old_id)
            if old is not None:
                old.image = None

    def _run_depth_priors(self) -> None:
        """DepthNet for the queued keyframes whose run track() deferred, outside the state
        lock; each then starts from the priors' depth as it would have in line."""
        with self._lock:
            todo = [(k, self.keyframes[k].depth_input, self._generation) for k in self._pending
                    if self.keyframes[k].depth_input is not None]
        for kid, x, generation in todo:
            with self._lock:
                history = self._keyframes_before(kid)
            raw, disp = self.initializer.depth_prior(x, history, self.grid_hw)
            with self._lock:
                if generation == self._generation and self.keyframes[kid].depth_input is not None:
                    self._set_depth_prior(self.keyframes[kid], raw, disp)  # (else a new session meanwhile)

    def _keyframes_before(self, kid: int) -> list[Keyframe]:
        """The active keyframes older than kid: the history its depth prior is scaled over."""
        return [self.keyframes[k] for k in self.active if k < kid]

    def _set_depth_prior(self, kf: Keyframe, raw: torch.Tensor, disp: torch.Tensor) -> None:
        kf.prior_disp, kf.disp, kf.depth_input = raw, disp, None
        if self.cfg.depth_prior_weight > 0:
            kf.disp_prior = disp.clone()

    def _plan_mapping(self) -> "_MappingJob | None":
        """Under the state lock: the graph changes the pending keyframes bring (warm-up
        graph, or their edges and the window's retirements) and a snapshot of the window."""
        if not self.has_pending:
            return None
        for kid in self._pending:  # (queued after _run_depth_priors: rare, so run here, in the lock)
            kf = self.keyframes[kid]
            if kf.depth_input is not None:
                self._set_depth_prior(kf, *self.initializer.depth_prior(kf.depth_input, self._keyframes_before(kid),
                                                                        self.grid_hw))
        pending, self._pending = self._pending, []
        warmup = not self.initialized
        if warmup:
            if self.cfg.warmup_depth_scale:
                self._warmup_poses_to_depth_scale()
            ids = self.active
            self.edges = [(ids[n], ids[m]) for n, m in _band_pairs(len(ids), self.cfg.init_edge_radius)]
        else:
            for kid in pending:
                if kid not in self.active:
                    continue
                p = self.active.index(kid)
                for k in range(1, min(self.cfg.edge_radius, p) + 1):
                    other = self.active[p - k]
                    self.edges += [(kid, other), (other, kid)]
            while len(self.active) > self.cfg.window_keyframes:
                self._retire(self.active.pop(0))
            self.edges = [(i, j) for i, j in self.edges if i in self.active and j in self.active]
        ids = list(self.active)
        pos = {k: n for n, k in enumerate(ids)}
        edges = [(i, j) for i, j in self.edges if i in pos and j in pos]
        # The two oldest poses stay fixed: they set the gauge and carry the scale forward
        # (the warm-up fixes only the first).
        fixed_ids = {ids[0]} if warmup else set(ids[:2])
        return _MappingJob(
            warmup=warmup, generation=self._generation, ids=ids, edges=edges,
            rounds=self.cfg.init_iterations if warmup else self.cfg.update_iterations,
            fixed=torch.tensor([k in fixed_ids for k in ids]),
            G=torch.stack([self.keyframes[k].G for k in ids]), disp=torch.stack([self.keyframes[k].disp for k in ids]),
            images={k: self.keyframes[k].image for k in ids}, prior=self._prior_stack(ids),
            scale_prior=self._scale_prior_stack(ids), depthnet=self._depthnet_stack(ids, warmup),
            scale_target=None if warmup else self._anchor_scale,
            # (not the warm-up's ratio: its map is not yet of one scale; on fast 5 its keyframes'
            # ratios spread by 0.35 in log, the next twenty's by 0.05)
            sets_anchor=(not warmup and self.scale_anchor_gain > 0 and self._anchor_scale is None
                         and ids[0] > self._warmup_last_id))

    def _optimize(self, job: "_MappingJob"):
        """Rounds of (update operator -> dense BA) over the job's window, outside the state
        lock; returns poses, depths and the share of confident BA-grid pixels on the newest
        keyframe's edges."""
        ids, edges = job.ids, job.edges
        G, disp = job.G, job.disp
        if not edges:
            return G, disp, 0.0
        pos = {k: n for n, k in enumerate(ids)}
        ii = torch.tensor([pos[i] for i, _ in edges])
        jj = torch.tensor([pos[j] for _, j in edges])
        grid = pixel_grid(*self.grid_hw)
        new_edges = [n for n, (i, j) in enumerate(edges) if ids[-1] in (i, j)]
        valid_share = 0.0
        # A new edge's DIS starts from the chained motion-filter flow, unless the priors gave
        # the keyframe its pose: then from the flow that pose and the depth induce (paper III-B).
        hint = None if getattr(self.initializer, "induces_edge_flow", False) else self._chain_flow
        for _ in range(job.rounds):
            G, disp, tw, _ = self._round(G, disp, ii, jj, grid,
                                         lambda induced: self.operator.targets(job.images, edges, induced, hint),
                                         job.fixed, self.ba_params, job.prior, job.scale_prior)
            if new_edges:
                valid_share = float((tw[new_edges, ..., 0] > 0.1).double().mean())
        if job.depthnet is not None:
            observed = job.prior_scale = self._observed_prior_scale(job.depthnet, G, disp, tw, ii, jj)
            if job.scale_target is not None and observed is not None:
                # Undo a share of the drift (the flows barely see the window's scale; DepthNet's
                # per-frame scale noise averages out over the keyframes that the gain spans).
                G, disp = _scaled_about_first(G, disp, (observed / job.scale_target) ** self.scale_anchor_gain)
        return G, disp, valid_share

    def _observed_prior_scale(self, depthnet, G, disp, tw, ii, jj) -> float | None:
        """Map inverse depth per unit of DepthNet's (depthnet: (N, h, w), NaN where none) where the
        flows determine depth: the median over keyframes of each one's information-weighted mean
        log-ratio, or None where no keyframe has information."""
        term = ScalePrior.build(depthnet, log_depth_information(G, disp, self.K_ba, ii, jj, tw), 1.0)
        if term is None:
            return None
        logs = term.mean_log_ratio(disp)[term.u.sum(1) > 0]
        return float(torch.exp(logs.median())) if len(logs) else None

    def _round(self, G, disp, ii, jj, grid, measure, fixed, params: BAParams, prior=None, scale_prior=None):
        """One round of the optimisation: the flow the estimate induces on every edge ->
        measure(induced) -> (targets, weights) -> dense BA. Returns poses, depths, the weights
        (torch) and the BA report."""
        induced = (project_edges(G[ii], G[jj], disp[ii], self.K_ba, grid).coords - grid).numpy().astype(np.float32)
        targets, weights = measure(induced)
        tw = torch.from_numpy(weights).double()
        G, disp, report = dense_ba(G, disp, self.K_ba, ii, jj, torch.from_numpy(targets).double(), tw, fixed, params,
                                   prior, scale_prior)
        return G, disp, tw, report

    def _apply_mapping(self, job: "_MappingJob", G, disp, share: float) -> None:
        """Under the state lock: write the optimised window back. Keyframes the frontend
        added meanwhile keep their pose relative to the newest optimised one."""
        if job.generation != self._generation:  # a new session started meanwhile
            return
        newest = self.keyframes[job.ids[-1]]
        correction = se3_inv(job.G[-1]) @ G[-1]
        for n, k in enumerate(job.ids):
            self.keyframes[k].G = G[n]
            self.keyframes[k].disp = disp[n]
        for k in self.active:
            if k > newest.id:
                self.keyframes[k].G = se3_orthonormalize(self.keyframes[k].G @ correction)
        if job.sets_anchor:
            self._anchor_scale = job.prior_scale
        if job.warmup:
            self.initialized = True
            self._warmup_prior_scale, self._warmup_last_id = job.prior_scale, job.ids[-1]
        elif share < self.cfg.min_valid_fraction:
            self.lost_count += 1
            self._just_lost = True
            self._new_session()
        else:
            self._remove_redundant_keyframe()

    def _remove_redundant_keyframe(self) -> None:
        """DROID's test after a window round: when the keyframes either side of the
        third-newest optimised one are closer than 2 x keyframe_removal_px, it adds no
        baseline; it leaves the graph (its neighbours get an edge instead) and its frame is
        interpolated like a non-keyframe."""
        if self.cfg.keyframe_removal_px <= 0:
            return
        mapped = self._mapped_ids()[2:]  # (never a gauge keyframe)
        if len(mapped) < 3:
            return
        a, r, b = (self.keyframes[k] for k in (self.active[self.active.index(mapped[-3]) - 1], *mapped[-3:-1]))
        if frame_distance(a.G, b.G, a.disp, b.disp, self.K_ba) >= 2 * self.cfg.keyframe_removal_px:
            return
        self.active.remove(r.id)
        self.edges = [e for e in self.edges if r.id not in e]
        self.edges += [e for e in ((a.id, b.id), (b.id, a.id)) if e not in self.edges]
        if r.flow_from_prev is not None and b.flow_from_prev is not None:
            b.flow_from_prev = compose_flows(r.flow_from_prev, b.flow_from_prev)
        else:
            b.flow_from_prev = None
        b.prior_step = None  # (PoseNet's step was from r)
        self.operator.forget(r.id)
        T_a_r = (a.G @ se3_inv(r.G)).numpy()
        for n in range(len(self.records) - 1, -1, -1):  # r's frame and those tracked against it
            rec = self.records[n]
            if rec.keyframe_id == r.id:
                self.records[n] = _FrameRecord(rec.index, rec.stamp_ns, a.id, False, T_a_r @ rec.T_kf_cam)
            elif rec.keyframe_id == a.id:
                break
        del self.keyframes[r.id]
        self.removed_keyframes += 1

    def _warmup_poses_to_depth_scale(self) -> float | None:
        """Give the warm-up's translations the depth prior's scale. PoseNet reads speed poorly
        (on `fast` its steps are 2.3x short against DepthNet's depth) and the two-view guess
        only continues a step length, so the warm-up's depths and poses start in two scales,
        which the BA settles by shrinking the map. Flow cannot tell: DIS started from the
        short step's induced flow stays near it. So each warm-up step's length is searched
        along its direction for the smallest photometric error of the previous keyframe
        warped with its DepthNet depth; the median of the best factors rescales every step.
        Returns the factor, or None when the priors gave no depth."""
        kfs = [self.keyframes[k] for k in self.active]
        if len(kfs) < 2 or any(kf.prior_disp is None for kf in kfs[:-1]):
            return None
        steps = [b.G @ se3_inv(a.G) for a, b in zip(kfs[:-1], kfs[1:])]  # T_b_a, before any change
        best = [f for f in (self._best_step_factor(a, b, T) for a, b, T in zip(kfs[:-1], kfs[1:], steps))
                if f is not None]
        if not best:
            return None
        factor = float(np.median(best))
        for a, b, T in zip(kfs[:-1], kfs[1:], steps):
            T = T.clone()
            T[:3, 3] *= factor
            b.G = T @ a.G
        self.warmup_scale_factor = factor
        return factor

    def _best_step_factor(self, a: Keyframe, b: Keyframe, T: torch.Tensor) -> float | None:
        """The factor on the translation of T (T_b_a, b's pose from a; 0.25x-4x) whose induced
        flow, with a's depth, best explains image b (median grey-level error), or None without motion."""
        if float(torch.linalg.norm(T[:3, 3])) < 1e-9:
            return None
        errors = []
        for f in STEP_SEARCH_FACTORS:
            Tf = T.clone()
            Tf[:3, 3] *= f
            flow = induced_flow(a.G[None], (Tf @ a.G)[None], a.disp[None], self.K_ba)[0].numpy()
            _, photo, inside = photometric_check(a.image, b.image, upsample_flow(flow, self.s, a.image.shape[:2]))
            errors.append(float(np.median(photo[inside])) if inside.mean() > 0.2 else np.inf)
        n = int(np.argmin(errors))
        return float(STEP_SEARCH_FACTORS[n]) if np.isfinite(errors[n]) else None

    def _prior_stack(self, ids: list[int]) -> torch.Tensor | None:
        """(N, h, w) prior inverse depths of the window, NaN (no pull) where a keyframe has none."""
        if self.cfg.depth_prior_weight <= 0:
            return None
        return self._nan_filled_stack([self.keyframes[k].disp_prior for k in ids])

    def _scale_prior_stack(self, ids: list[int]) -> torch.Tensor | None:
        """(N, h, w) DepthNet's own inverse depths of the window times the ratio the warm-up settled
        at (NaN where a keyframe has none): the scale prior's targets. None before the warm-up has
        set that ratio (the first flows set the map's scale)."""
        if self.cfg.depth_scale_weight <= 0 or self._warmup_prior_scale is None:
            return None
        return self._nan_filled_stack([self.keyframes[k].prior_disp for k in ids], self._warmup_prior_scale)

    def _depthnet_stack(self, ids: list[int], warmup: bool) -> torch.Tensor | None:
        """DepthNet's own inverse depths of the window where a run measures the map against them:
        a warm-up's for the scale prior, a later run's for the scale anchor."""
        wanted = self.cfg.depth_scale_weight > 0 if warmup else self.scale_anchor_gain > 0
        return self._nan_filled_stack([self.keyframes[k].prior_disp for k in ids]) if wanted else None

    def _nan_filled_stack(self, maps: list, scale: float = 1.0) -> torch.Tensor | None:
        """(N, h, w) float64 stack of per-keyframe maps times `scale`, NaN (no pull) where a keyframe
        has none; None when none has one."""
        if all(m is None for m in maps):
            return None
        none = torch.full(self.grid_hw, float("nan"), dtype=torch.float64)
        return torch.stack([none if m is None else scale * m.double() for m in maps])

    def _two_view_rotation(self, last, check, G_init: torch.Tensor) -> torch.Tensor:
        """The initializer's pose with its rotation relative to `last` replaced by the
        essential matrix's of the motion-filter flow (its translation is kept)."""
        guess = relative_pose_from_flow(*check, self.K_full)
        if guess is None:
            return G_init
        T_new_last = G_init @ torch.linalg.inv(last.G)
        T_new_last[:3, :3] = torch.from_numpy(guess[0][:3, :3])
        return T_new_last @ last.G

    def _two_view_guess(self, history, check, G_init: torch.Tensor) -> torch.Tensor:
        """Rotation and translation direction from the essential matrix of the motion-filter
        flow; the step length continues the previous step (or a small one at the start)."""
        last = history[-1]
        guess = relative_pose_from_flow(*check, self.K_full)
        if guess is None:
            return G_init
        T_new_last = torch.from_numpy(guess[0])
        if len(history) >= 2:
            step = float(torch.linalg.norm((last.G @ torch.linalg.inv(history[-2].G))[:3, 3]))
        else:
            step = 0.1  # against inverse depth 1: a baseline a tenth of the scene depth
        T_new_last[:3, 3] *= step
        return T_new_last @ last.G

    def _chain_flow(self, i: int, j: int) -> np.ndarray | None:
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

    def _motion_only(self, kf: Keyframe, xy: np.ndarray, photo: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Pose of a non-keyframe from the motion-filter flow against its keyframe
        (xy, photo, inside: that flow's photometric_check)."""
        conf = (np.exp(-(photo / self.cfg.photo_sigma) ** 2) * inside).astype(np.float32)
        target, weight = pool_to_grid(xy, conf, self.s)
        G = torch.stack([kf.G, kf.G.clone()])
        disp = torch.stack([kf.disp, kf.disp])
        tw = torch.from_numpy(weight).double()[None]
        G, _, _ = dense_ba(G, disp, self.K_ba, torch.tensor([0]), torch.tensor([1]),
                           torch.from_numpy(target).double()[None], tw, torch.tensor([True, False]),
                           BAParams(iterations=4, motion_only=True, huber_px=self.cfg.huber_px))
        return (kf.G @ se3_inv(G[1])).numpy()
