"""The worker thread that owns the VisualOdometry. Callbacks only enqueue;
the engine runs here, so the executor never waits on it. With background
mapping a second thread runs the window optimisation (VisualOdometry.map_pending)
while the worker goes on tracking frames. No rclpy imports: the worker is plain
threading and testable on its own."""
from __future__ import annotations

import collections
import concurrent.futures
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Callable

import numpy as np

from sginit_ros.data.frame import Frame
from sginit_ros.frontend.types import TrackResult
from sginit_ros.ros.inputs import STAMP_REJECTIONS, RateLimitedWarnings, StampScreen


@dataclass
class FrameItem:
    frame: Frame
    frame_id: str  # the image's header.frame_id
    received_ns: int  # time.monotonic_ns() at arrival, for latency


@dataclass
class WorkerOutput:
    item: FrameItem
    result: TrackResult
    latency_ms: float  # arrival -> result
    reset_reason: str | None  # why the tracker was reset just before this frame


DRAIN_CHECK_FRAMES, DRAIN_MIN_FRAMES = 10, 2  # a held queue must shrink by 2 frames every 10 that arrive


class VoWorker:
    """Bounded queue in front of the engine.

    live=True: a full queue drops its oldest frame (counted), so the newest
    image is always the next one processed (where the tracker waits for the mapper,
    frontend.max_mapping_lag, the queue holds up to warmup_queue_size frames from a map session's
    start until it has drained after the warm-up: tracked late, not lost; a queue full after that,
    or a hold that does not drain, lifts the wait, _lift_mapping_wait, and a hold that still does
    not drain is thinned); live=False (replay): submit blocks
    until there is room, so every frame is processed in order.
    background_mapping=True: new keyframes are optimised on a mapper thread
    (frames keep flowing meanwhile); on_mapped(vo) runs there after each
    optimisation, e.g. to publish the refined keyframes. An odometry with pipelined mapping
    maps on its own thread: on_mapped(vo) then runs here, after a frame whose track() wrote an
    optimisation back.
    """

    def __init__(self, make_vo: Callable, on_output: Callable[[WorkerOutput], None],
                 log_warning: Callable[[str], None], live: bool = True, queue_size: int = 4,
                 background_mapping: bool = False, on_mapped: Callable | None = None,
                 max_stamp_jump_s: float = 0.0, warmup_queue_size: int = 0):
        self._make_vo = make_vo
        self.background_mapping = background_mapping
        self._on_mapped = on_mapped
        self.vo = self._new_vo()
        self._on_output = on_output
        self._warn = log_warning
        self.live = live
        self.queue_size = max(1, int(queue_size))
        self.warmup_queue_size = max(self.queue_size, int(warmup_queue_size))
        self._holding = False  # the queue bound is warmup_queue_size (a map session starts, the tracker waits)
        self._held, self._held_len = 0, 0  # frames queued while holding since the last drain check; the
        # queue's length at that check
        self._queue: collections.deque = collections.deque()
        self._calls: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._busy = False
        self.stats = {"processed": 0, "dropped": 0, "resets": 0, "engine_errors": 0, "mapping_runs": 0,
                      "mapping_wait_lifted": 0,
                      **{kind: 0 for kind in STAMP_REJECTIONS}}
        self._stamps = StampScreen(max_stamp_jump_s)
        self._refusal_warnings = RateLimitedWarnings(log_warning)
        self.last_accepted: float | None = None  # time.monotonic() of the newest frame tracked
        self.last_refusal: float | None = None  # and of the newest refused
        self._map_wanted = False
        self._map_busy = False
        self._mapper_error: str | None = None  # set by the mapper, handled by the worker (it owns resets)
        self._mapper = threading.Thread(target=self._map_loop, name="sginit_vo_mapper", daemon=True) \
            if self.background_mapping else None
        self._last_stamp = None
        self._last_K = None
        self._last_size = None
        self._proc_ms = collections.deque(maxlen=50)
        self._thread = threading.Thread(target=self._run, name="sginit_vo_worker", daemon=True)

    # ------------------------------------------------------------ producer side
    def start(self) -> None:
        self._thread.start()
        if self._mapper is not None:
            self._mapper.start()

    def submit(self, item: FrameItem, timeout: float | None = None) -> bool:
        with self._cond:
            if self._stopping:
                return False
            if self.live:
                # (held from a session's start, or a lift, until the queue has drained)
                if not self.vo.initialized and self.vo.waits_for_mapper:
                    self._holding, self._held, self._held_len = True, 0, len(self._queue)
                elif len(self._queue) < self.queue_size:
                    self._holding = False
                elif self._holding and self._held >= DRAIN_CHECK_FRAMES:
                    # a hold must drain: by DRAIN_MIN_FRAMES every DRAIN_CHECK_FRAMES frames, else first
                    # the tracker stops waiting, then, if it still does not catch up, every other held
                    # frame goes (gaps of one frame, not the whole backlog at once: that loses track)
                    if len(self._queue) > self._held_len - DRAIN_MIN_FRAMES:
                        if self.vo.waits_for_mapper:
                            self._lift_mapping_wait()
                        else:
                            held = list(self._queue)
                            kept = held[(len(held) + 1) % 2::2]  # (the newest held frame stays)
                            self.stats["dropped"] += len(self._queue) - len(kept)
                            self._queue = collections.deque(kept)
                    self._held, self._held_len = 0, len(self._queue)
                elif not self._holding and self.vo.waits_for_mapper:
                    self._lift_mapping_wait()
                self._held += self._holding and self.vo.initialized
                while len(self._queue) >= (self.warmup_queue_size if self._holding else self.queue_size):
                    self._queue.popleft()
                    self.stats["dropped"] += 1
            else:
                ok = self._cond.wait_for(lambda: len(self._queue) < self.queue_size or self._stopping, timeout)
                if not ok or self._stopping:
                    return False
            self._queue.append(item)
            self._cond.notify_all()
        return True

    def _lift_mapping_wait(self) -> None:
        """The queue is full after the warm-up has drained, or the warm-up's backlog does not drain
        (DRAIN_MIN_FRAMES every DRAIN_CHECK_FRAMES frames: 20% spare capacity): tracker and mapper in
        turn do not keep up with the camera. Rather than drop frames at every keyframe or fall
        further behind, the tracker stops waiting for the mapper (background mapping, as with
        frontend.max_mapping_lag -1) for the rest of this session; the queued frames stay held while
        they drain at that rate."""
        self.vo.mapping_wait_lifted = True
        self._holding, self._held, self._held_len = True, 0, len(self._queue)
        self.stats["mapping_wait_lifted"] += 1
        self._warn(f"tracking and mapping in turn do not keep up with the camera ({len(self._queue)} frames "
                   "queued): the tracker no longer waits for the mapper (frontend.max_mapping_lag) until the "
                   "next reset, so live poses will differ from an offline run's")

    def call_soon(self, fn: Callable) -> concurrent.futures.Future:
        """Queue fn(vo) to run on the worker thread between two frames; the future gets
        its result or its exception (callers that must not block poll it)."""
        future: concurrent.futures.Future = concurrent.futures.Future()

        def task(vo):
            try:
                future.set_result(fn(vo))
            except Exception as exc:  # noqa: BLE001 - handed back to the caller
                future.set_exception(exc)

        with self._cond:
            self._calls.append(task)
            self._cond.notify_all()
        if not self._thread.is_alive():
            raise RuntimeError("the VO worker is not running")
        return future

    def reset_soon(self, reason: str) -> concurrent.futures.Future:
        return self.call_soon(lambda vo: self._reset(reason))

    def stop(self, drain: bool = True, timeout: float | None = None) -> None:
        """Stop after the queued frames (drain) or at once; joins the thread."""
        with self._cond:
            self._stopping = True
            if not drain:
                self._queue.clear()
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self._mapper is not None and self._mapper.is_alive():
            self._mapper.join(timeout)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Until no frame is queued or being tracked and the mapper has nothing left."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._queue and not self._busy and not self._mapping_due(),
                                       timeout)

    def _mapping_due(self) -> bool:
        return self._mapper is not None and (self._map_wanted or self._map_busy)

    @property
    def queued(self) -> int:
        return len(self._queue)

    @property
    def processing_fps(self) -> float:
        return 1000.0 / float(np.mean(self._proc_ms)) if self._proc_ms else 0.0

    # ------------------------------------------------------------ worker side
    def _new_vo(self):
        return self._make_vo()  # (built with the worker's background_mapping: the mapper thread runs it)

    def _reset(self, reason: str) -> None:
        self._warn(f"resetting the tracker: {reason}")
        self.vo = self._new_vo()
        self.stats["resets"] += 1
        self._last_stamp = self._last_K = self._last_size = None

    def _needs_reset(self, frame: Frame) -> str | None:
        if self._last_stamp is not None and frame.stamp_ns < self._last_stamp:
            return (f"stamp jumped backwards by {(self._last_stamp - frame.stamp_ns) / 1e9:.3f} s "
                    "(a looped bag or a clock reset)")
        if self._last_size is not None and frame.size != self._last_size:
            return f"image size changed from {self._last_size[1]}x{self._last_size[0]} to {frame.size[1]}x{frame.size[0]}"
        if self._last_K is not None and not np.allclose(frame.K, self._last_K, rtol=1e-4, atol=1e-6):
            return "camera intrinsics changed"
        return None

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._queue or self._calls or self._stopping)
                calls = list(self._calls)
                self._calls.clear()
                item = self._queue.popleft() if self._queue else None
                if item is None and not calls and self._stopping:
                    self._cond.notify_all()
                    return
                self._busy = True
                self._cond.notify_all()  # room in the queue for a blocked producer
            for task in calls:
                task(self.vo)
            if item is not None:
                self._process(item)
            with self._cond:
                self._busy = False
                self._cond.notify_all()

    @property
    def refused_kinds(self) -> tuple[str, ...]:
        return tuple(k for k in STAMP_REJECTIONS if self.stats[k])

    def _process(self, item: FrameItem) -> None:
        frame = item.frame
        refusal, jump = self._stamps.screen(frame.stamp_ns)
        if refusal is not None:  # before the engine sees it
            self.stats[refusal] += 1
            self.last_refusal = time.monotonic()
            self._refusal_warnings(refusal, self.stats[refusal], f"skipping frame {frame.index}: {jump}")
            return
        reason = self._needs_reset(frame) or jump
        if self._mapper_error is not None:
            reason, self._mapper_error = self._mapper_error, None
        if reason:
            self._reset(reason)
        t = time.perf_counter()
        runs, timeouts = self.vo.mapping_runs, self.vo.mapping_wait_timeouts
        try:
            result = self.vo.track(frame)
        except Exception:  # noqa: BLE001 - an engine failure must not take the node down
            self.stats["engine_errors"] += 1
            self._warn(f"engine error on frame {frame.index} (tracker reset):\n{traceback.format_exc(limit=5)}")
            self._reset("engine error")
            return
        if self.vo.mapping_wait_timeouts != timeouts:
            self._warn(f"frame {frame.index}: the mapper did not catch up within frontend.max_mapping_lag's wait; "
                       "tracking went on without it")
        self._proc_ms.append(1000 * (time.perf_counter() - t))
        self.last_accepted = time.monotonic()
        self._last_stamp, self._last_K, self._last_size = frame.stamp_ns, frame.K, frame.size
        self.stats["processed"] += 1
        latency = (time.monotonic_ns() - item.received_ns) / 1e6
        if self._mapper is not None and (self.vo.has_pending or self.vo.has_work_ahead):
            with self._cond:
                self._map_wanted = True
                self._cond.notify_all()
        try:
            self._on_output(WorkerOutput(item, result, latency, reason))
            if self.vo.pipelined and self._on_mapped is not None and self.vo.mapping_runs != runs:
                self._on_mapped(self.vo)  # (pipelined mapping wrote an optimisation back during track)
        except Exception:  # noqa: BLE001 - a publishing failure is logged, the engine goes on
            self._warn(f"publishing failed for frame {frame.index}:\n{traceback.format_exc(limit=5)}")

    def _map_loop(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._map_wanted or (self._stopping and not self._thread.is_alive()),
                                    timeout=0.5)
                if not self._map_wanted:
                    if self._stopping and not self._thread.is_alive():
                        return
                    continue
                self._map_wanted, self._map_busy = False, True
            vo = self.vo  # (a reset may swap it; the old one's run is then simply dropped)
            try:
                ran = vo.map_pending()
            except Exception:  # noqa: BLE001 - the worker resets the tracker before its next frame
                ran = False
                self.stats["engine_errors"] += 1
                self._warn(f"engine error while mapping (tracker reset):\n{traceback.format_exc(limit=5)}")
                self._mapper_error = "engine error while mapping"
            if ran:
                self.stats["mapping_runs"] += 1
                try:
                    if self._on_mapped is not None and vo is self.vo:
                        self._on_mapped(vo)
                except Exception:  # noqa: BLE001 - a publishing failure is logged, mapping goes on
                    self._warn(f"publishing the map failed:\n{traceback.format_exc(limit=5)}")
            with self._cond:
                self._map_busy = False
                self._map_wanted = self._map_wanted or (ran and vo.has_pending)  # (one keyframe per run)
                self._cond.notify_all()
