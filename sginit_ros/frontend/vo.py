"""`VisualOdometry`: the facade every driver (batch CLI, ROS node, bag replay) uses.

track(frame) -> TrackResult for every frame; finish() -> Trajectory; reset(). Inside: motion filter
-> keyframe? -> warm-up initialisation or a sliding-window round of (update operator -> dense BA).
Non-keyframes get a motion-only pose relative to their keyframe, interpolated between the refined
keyframes in the final trajectory. No ROS imports.

With background_mapping=True, track() stops after the motion filter (a pose for the frame, new
keyframes queued) and map_pending(), called from another thread, runs the window optimisation of
the oldest queued keyframe (DROID's frontend/backend split); a mapper over
frontend.max_pending_keyframes behind takes all in one round, and with frontend.max_mapping_lag >= 0
track() waits for a mapper that many keyframes behind. With frontend.mapping_schedule pipelined
(frontend/pipelined.py) keyframe k's optimisation runs beside the tracker and is written back when
k+1 is made: a fixed schedule, so a batch run and a live run that drops no frame give the same poses.
"""
from __future__ import annotations

import threading
from collections import deque

import cv2
import numpy as np
import torch

from sginit_ros.allocator import reuse_freed_memory
from sginit_ros.backend.dis_operator import DisFlowOperator, DisParams
from sginit_ros.backend.global_ba import refine_globally
from sginit_ros.backend.mapper import Mapper
from sginit_ros.backend.scale import ScaleKeeper
from sginit_ros.config import FrontendConfig
from sginit_ros.data.frame import Frame, fit_frame
from sginit_ros.frontend.frame_pose import frame_pose
from sginit_ros.frontend.initializers import DefaultInit, Initializer
from sginit_ros.frontend.keyframe_graph import KeyframeGraph
from sginit_ros.frontend.keyframe_pose import two_view_guess, two_view_rotation
from sginit_ros.frontend.map_depth_start import keyframe_depth_start
from sginit_ros.frontend.motion_filter import Motion, MotionFilter
from sginit_ros.frontend.pipelined import PipelinedMapping
from sginit_ros.frontend.types import Keyframe, Status, Trajectory, TrackResult
from sginit_ros.geometry.camera import scale_intrinsics
from sginit_ros.geometry.flow import upsample_flow
from sginit_ros.modes import resolve_frontend

MAPPER_WAIT_S = 10.0  # the most track() waits for the mapper (a stalled one must not stall the tracker)


class VisualOdometry:
    """cfg: auto values resolve as in a batch run for the initializer's mode (modes.resolve_frontend).
    background_mapping: see the module docstring. keep_retired_depth=False (vo_node): keyframes leaving
    the window keep their pose only (no keyframes.npz), but those the final global BA can still reach."""

    def __init__(self, cfg: FrontendConfig | None = None, initializer: Initializer | None = None,
                 operator=None, background_mapping: bool = False, keep_retired_depth: bool = True):
        self.initializer = initializer or DefaultInit()
        self.cfg = resolve_frontend(cfg or FrontendConfig(), self.initializer.mode)
        reuse_freed_memory()  # the BA's MB-sized tensors, without a page fault per page per step
        self.background_mapping = background_mapping
        self.pipelined = self.cfg.mapping_schedule == "pipelined" and not background_mapping  # (a caller's choice wins)
        self._pipeline = PipelinedMapping()
        self._frames_in_flight = deque(maxlen=8)  # pipelined: (frame log row, motion check) since the keyframe
        self.mapping_runs = 0  # optimisations written back (a caller publishes the map when it grows)
        self.mapping_wait_timeouts = 0  # track() calls that gave up waiting on frontend.max_mapping_lag
        self.mapping_wait_lifted = False  # set by a live worker that cannot keep up: track() no longer waits
        self._lock = threading.RLock()  # the map state, between track() and map_pending()
        self._map_lock = threading.Lock()  # one mapping run at a time
        self.size = (self.cfg.image_height, self.cfg.image_width)
        self.s = self.cfg.ba_downsample
        self.grid_hw = (self.size[0] // self.s, self.size[1] // self.s)
        self._operator_arg = operator
        self.motion = MotionFilter(self.cfg, self.cfg.motion_filter_preset)
        self.graph = KeyframeGraph(self.cfg, lambda kid: self.operator.forget(kid), keep_retired_depth)
        self.reset()

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget everything (a new recording or camera)."""
        with self._lock:
            self._pipeline.discard()
            self._frames_in_flight.clear()
            self.operator = self._operator_arg or DisFlowOperator(
                self.s, DisParams(self.cfg.flow_preset, self.cfg.fb_sigma, self.cfg.photo_sigma,
                                  self.cfg.flow_recompute_px, self.cfg.flow_recompute_window, self.cfg.flow_prewarp,
                                  self.cfg.flow_threads, self.cfg.flow_residual_preset))
            self.graph.clear()
            self.scale = ScaleKeeper(self.cfg.scale_anchor_gain, self.cfg.warmup_depth_scale)
            self.mapper = Mapper(self.cfg, self.graph, self.initializer, self.operator, self.scale, self._lock,
                                 self.grid_hw)
            self.motion.restart()
            self.K_full = self.K_ba = None
            self.lost_count = 0
            self._last_pose = np.eye(4)
            self._just_lost = False
            self.initializer.reset()

    def track(self, frame: Frame) -> TrackResult:
        """The frame's pose. A new keyframe is optimised before returning unless
        background_mapping is set (then map_pending() does it)."""
        if self.has_work_ahead:  # (not done by a mapper thread yet: done here, or waited for)
            self.map_pending()
        with self._lock:
            if self.waits_for_mapper and not self.mapper.wait_for_backlog(self.cfg.max_mapping_lag, MAPPER_WAIT_S):
                self.mapping_wait_timeouts += 1
            result, kf = self._track_frame(frame)
        if kf is None or self.background_mapping or self.pipelined:
            return result
        self.map_pending()
        with self._lock:
            return self._keyframe_result(frame, kf, result.notes)

    @property
    def waits_for_mapper(self) -> bool:
        """Whether track() waits for a mapper that falls behind (frontend.max_mapping_lag)."""
        return self.background_mapping and self.cfg.max_mapping_lag >= 0 and not self.mapping_wait_lifted

    @property
    def has_pending(self) -> bool:
        """Whether map_pending() has work (new keyframes, or a complete warm-up)."""
        return self.mapper.has_work

    @property
    def has_work_ahead(self) -> bool:
        """Warm-up work map_pending() can do ahead (Mapper.look_ahead) where the frames wait for it: in line,
        or live with the tracker waiting for the mapper (its effect on them then does not depend on timing)."""
        return (not self.background_mapping or self.waits_for_mapper) and self.mapper.work_ahead_due

    def map_pending(self) -> bool:
        """Optimise what track() queued: the warm-up once it is complete (before, its work ahead),
        else a window round over the next new keyframe(s) (Mapper.next_batch). Safe to call from
        another thread; returns whether an optimisation ran (call again while has_pending)."""
        with self._map_lock:
            mapper = self.mapper
            mapper.run_depth_priors(self.K_ba)
            with self._lock:
                job = mapper.plan(self.K_ba)
            if job is None:
                if self.has_work_ahead:
                    mapper.look_ahead(self.K_ba)
                return False
            try:
                result = mapper.optimize(job)
            except BaseException:
                with self._lock:
                    mapper.notify(failed=True)  # (a tracker waiting on the lag bound goes on; the caller resets)
                raise
            with self._lock:
                self._apply(job, result)
            return True

    def _apply(self, job, result) -> str:
        """Under the state lock: write an optimisation back (a lost map starts a new session)."""
        outcome = self.mapper.apply(job, result)
        if outcome == "lost":
            self.lost_count += 1
            self._just_lost = True
            self._new_session()
        self.mapping_runs += 1
        self.mapper.notify()
        return outcome

    def _settle(self) -> None:
        """Pipelined, under the state lock: wait for the optimisation in flight and write it back
        (the schedule's one barrier: when a keyframe is made, at finish)."""
        done = self._pipeline.collect()
        if done is None:
            return
        newest = self.graph.keyframes[done[0].ids[-1]]
        if self._apply(*done) == "mapped":
            # the frames tracked meanwhile went through an older keyframe (_frame_pose); against this
            # one, optimised now, their flows give the poses an in-line run gives (the trajectory's
            # frames after its last keyframe come from them)
            log = self.graph.frames
            for n, check in self._frames_in_flight:
                if log.view("keyframe_id")[n] == newest.id:
                    log.view("T_kf_cam")[n] = self.motion.pose_against(newest, check, self.K_ba)[0]
        self._frames_in_flight.clear()

    def finish(self) -> Trajectory:
        """Every frame's pose (after map_all): keyframes refined, non-keyframes interpolated between them."""
        self.map_all()
        with self._lock:
            return self.graph.trajectory()

    def map_all(self) -> None:
        """Optimise everything queued (the pipelined job in flight, every pending keyframe)."""
        with self._lock:
            self._settle()
        while self.map_pending():
            pass

    def refine_globally(self, log=None):
        """The final global BA (backend/global_ba.py) when frontend.final_global_ba (retired keyframes
        keep their image then); returns the last round's BAReport, or None when there is nothing
        to refine. log(str): told of each round (200 keyframes take about a minute on 2 cores)."""
        if not self.cfg.final_global_ba:
            return None
        self.map_all()
        with self._lock:
            return refine_globally(self.graph, self.operator, self.cfg, self.K_ba, log)

    # ------------------------------------------------------------------ queries (the ROS outputs')
    def keyframe_history(self, last: int | None = None) -> list[tuple[int, np.ndarray]]:
        """(stamp_ns, current refined T_world_cam) of the newest `last` keyframes, oldest first."""
        with self._lock:
            return self.graph.history(last)

    def newest_mapped_keyframe(self) -> tuple[int, np.ndarray] | None:
        """(stamp_ns, BA-grid inverse depth) of the newest keyframe the mapper has optimised."""
        with self._lock:
            return self.graph.newest_mapped()

    @property
    def keyframe_count(self) -> int:
        return len(self.graph.keyframes)

    def keyframe_depths(self) -> dict[int, np.ndarray]:
        """Frame index -> BA-grid inverse depth of every keyframe (float32; retired ones only
        with keep_retired_depth)."""
        return self.graph.depths()

    keyframes = property(lambda self: self.graph.keyframes)  # dict[int, Keyframe]
    active = property(lambda self: self.graph.active)  # list[int], oldest first
    initialized = property(lambda self: self.graph.initialized)

    # ------------------------------------------------------------------ the frontend's steps
    def _track_frame(self, frame: Frame) -> tuple[TrackResult, Keyframe | None]:
        """The frontend half of track(): camera, motion filter, keyframe decision, the frame's
        pose; returns the result and the new keyframe (None for a non-keyframe)."""
        frame = fit_frame(frame, self.size, self.cfg.crop_center_y)
        notes = self._update_camera(frame.K)
        image = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        image = np.ascontiguousarray(image)
        self.initializer.observe(frame.image)  # SG-Init chains PoseNet over every frame
        if not self.graph.active:
            if self.pipelined:
                self._settle()  # (a job of the session a camera change just ended: dropped as stale)
            return self._session_start(frame, image, notes)
        last = self.graph.keyframes[self.graph.active[-1]]
        motion = self.motion.measure(last.image, image, self._motion_start(last, image))
        if not self.motion.wants_keyframe(motion, self.graph.initialized):
            T_kf_cam, cov = self._frame_pose(last, image, motion.flow, motion.check)
            if self.pipelined and last.id in self.graph.optimizing:
                self._frames_in_flight.append((len(self.graph.frames), motion.check))
            self.graph.add_frame(frame.index, frame.stamp_ns, last.id, T_kf_cam)
            pose = self._last_pose = self.graph.world_pose(last) @ T_kf_cam
            return TrackResult(frame.index, frame.stamp_ns, pose, False, self._status(notes), None, notes,
                               *cov), None
        if self.pipelined:
            self._settle()  # (the previous keyframe's optimisation is written back before this one is made)
            if not self.graph.active:  # (it lost the map: this frame starts the new session)
                return self._session_start(frame, image, notes)
            last = self.graph.keyframes[self.graph.active[-1]]
        # (with background or pipelined mapping the new keyframe is not optimised before its pose
        # is published: that pose comes from the motion filter, like a non-keyframe's)
        pose = cov = None
        if self.background_mapping or self.pipelined:
            T_kf_cam, cov = self._frame_pose(last, image, motion.flow, motion.check)
            pose = self.graph.world_pose(last) @ T_kf_cam
        kf = self._add_keyframe(frame, image, motion)
        if self.pipelined and self._start_mapping():
            return self._keyframe_result(frame, kf, notes), kf
        if pose is None:  # (track() optimises it and then builds the result)
            return TrackResult(frame.index, frame.stamp_ns, self.graph.world_pose(kf), True, Status.INITIALIZING,
                               notes=notes), kf
        self._last_pose = pose
        return TrackResult(frame.index, frame.stamp_ns, pose, True, self._status(notes),
                           kf.disp.numpy().astype(np.float32), notes, *cov), kf

    def _session_start(self, frame: Frame, image: np.ndarray, notes: list[str]) -> tuple[TrackResult, Keyframe]:
        """The first keyframe of a map session."""
        kf = self._add_keyframe(frame, image)
        if self.pipelined:
            self._start_mapping()
        return self._keyframe_result(frame, kf, notes), kf

    def _start_mapping(self) -> bool:
        """Pipelined: start optimising what is queued; a warm-up runs in line (no map before it)."""
        self._pipeline.start(self.mapper, self.K_ba)
        if self._pipeline.busy and not self.graph.initialized:
            self._settle()
            return True
        return False

    def _update_camera(self, K: np.ndarray) -> list[str]:
        """The intrinsics of this frame (a change starts a new map session); returns notes."""
        notes: list[str] = []
        if self.K_full is not None and not np.allclose(K, self.K_full, rtol=1e-3, atol=1e-3):
            notes.append("intrinsics changed: new map session")
            self._new_session()
        if self.K_full is None or notes:
            self.K_full = K
            Kb = scale_intrinsics(K, self.size, self.grid_hw)
            self.K_ba = torch.tensor([Kb[0, 0], Kb[1, 1], Kb[0, 2], Kb[1, 2]], dtype=torch.float64)
        return notes

    def _motion_start(self, last: Keyframe, image: np.ndarray) -> np.ndarray | None:
        """The motion filter's initial flow: its own flow extrapolated, or right after a keyframe
        the flow the priors' motion and depth induce (large motion is not under-read by DIS from
        zero), where at least frontend.flow_guess_min_px long, or None."""
        init = self.motion.extrapolated_flow()
        if init is None and (self.graph.initialized or (self.cfg.warmup_flow_guess and last.prior_disp is not None)):
            guess = self.initializer.flow_guess(last, [self.graph.keyframes[k] for k in self.graph.active], self.K_ba)
            min_px = self.cfg.flow_guess_min_px  # (0: any guess, not measured: as before the option)
            if guess is not None and (min_px == 0 or np.hypot(guess[..., 0], guess[..., 1]).mean() >= min_px):
                init = np.ascontiguousarray(upsample_flow(guess, self.s, image.shape[:2]), dtype=np.float32)
        return init

    def _frame_pose(self, last: Keyframe, image, flow, check) -> tuple[np.ndarray, tuple]:
        return frame_pose(self.graph, self.motion, self.K_ba, self.cfg, last, image, flow, check)

    def _add_keyframe(self, frame: Frame, image: np.ndarray, motion: Motion | None = None) -> Keyframe:
        graph = self.graph
        history = [graph.keyframes[i] for i in graph.active]
        # frontend.defer_depth_prior: DepthNet on the mapper (a keyframe's frame keeps its latency, but the
        # motion filter's start until then comes from a placeholder depth: less accurate than in line)
        defer = self.background_mapping and self.cfg.defer_depth_prior and self.initializer.defers_depth
        init = self.initializer.keyframe(image, history, self.grid_hw, graph.initialized, defer_depth=defer)
        G = init.G
        if history and motion is not None:
            if init.prior_step is not None and self.cfg.two_view_rotation:  # (only PoseNet gives a step)
                G = two_view_rotation(history[-1], motion.check, self.K_full, G)  # PoseNet's translation
            elif self.cfg.two_view_guess and not self.initializer.provides_pose:
                G = two_view_guess(history, motion.check, self.K_full, G)
        disp = keyframe_depth_start(self.cfg.map_depth_start, graph.initialized, history, G, init.prior_disp,
                                    init.disp, self.K_ba)
        kf = Keyframe(graph.next_id, frame.index, frame.stamp_ns, image, G, disp, graph.session,
                      motion.flow if motion is not None else None, prior_disp=init.prior_disp,
                      prior_step=init.prior_step, depth_input=init.depth_input)
        if self.cfg.depth_prior_weight > 0 and init.prior_disp is not None:
            kf.disp_prior = init.disp.clone()
        graph.add(kf)
        self.motion.restart()
        return kf

    def _new_session(self) -> None:
        """Start a new map anchored at the last pose (after loss or a camera change)."""
        self.graph.new_session(self._last_pose)
        self.scale.new_session()

    def _status(self, notes: list[str]) -> Status:
        if self._just_lost:  # (reported once, on the first result after the loss)
            self._just_lost = False
            notes.append("tracking lost: re-initialising a new map session at the last pose")
            return Status.LOST
        return Status.TRACKING if self.graph.initialized else Status.INITIALIZING

    def _keyframe_result(self, frame, kf: Keyframe, notes) -> TrackResult:
        pose = self._last_pose = self.graph.world_pose(kf)
        cov = None if kf.cov_world is None else kf.cov_world + kf.scale_walk.covariance(pose[:3, 3])
        return TrackResult(frame.index, frame.stamp_ns, pose, True, self._status(notes),
                           kf.disp.numpy().astype(np.float32), notes, cov, kf.cov_step)
