"""The VO worker (plain threads, no rclpy): its queue policy and background mapping."""
import time

import numpy as np
import pytest

from sginit_ros.config import FrontendConfig
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.frontend.vo import VisualOdometry
from sginit_ros.ros.worker import DRAIN_CHECK_FRAMES, FrameItem, VoWorker

SMALL = FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2)


@pytest.fixture(scope="module")
def urban():
    return SyntheticSource("urban", frames=40, seed=101, size=(96, 320), cached_frames=None)  # (read many times)


def test_live_queue_drops_the_oldest_frame_and_counts_it(urban):
    outputs, warnings = [], []
    worker = VoWorker(lambda: VisualOdometry(SMALL), outputs.append, warnings.append, live=True, queue_size=1)
    for f in list(urban)[:5]:  # (not started yet: nothing is taken off the queue)
        assert worker.submit(FrameItem(f, "cam", time.monotonic_ns()))
    assert worker.stats["dropped"] == 4 and worker.queued == 1
    worker.start()
    assert worker.wait_idle(timeout=30)
    worker.stop()
    assert [o.result.index for o in outputs] == [4] and not warnings  # the newest frame survived


def test_background_mapping_tracks_every_frame_and_hands_over_the_map(urban):
    outputs, mapped, warnings = [], [], []
    worker = VoWorker(lambda: VisualOdometry(SMALL, background_mapping=True, keep_retired_depth=False),
                      outputs.append, warnings.append, live=False, queue_size=2,
                      background_mapping=True, on_mapped=lambda vo: mapped.append(vo.newest_mapped_keyframe()))
    worker.start()
    for f in urban:
        assert worker.submit(FrameItem(f, "cam", time.monotonic_ns()), timeout=30)
    assert worker.wait_idle(timeout=60)
    worker.stop()
    assert [o.result.index for o in outputs] == list(range(len(urban))) and not warnings
    assert worker.stats["mapping_runs"] >= 1 and len(mapped) == worker.stats["mapping_runs"]
    stamps = [m[0] for m in mapped]
    assert stamps == sorted(stamps) and all(np.isfinite(m[1]).all() for m in mapped)
    traj = worker.vo.finish()
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err
    retired = [kf for kid, kf in worker.vo.keyframes.items() if kid not in worker.vo.active]
    assert retired and all(kf.disp is None for kf in retired)


def test_call_soon_runs_between_frames_and_hands_back_results_and_errors(urban):
    outputs = []
    worker = VoWorker(lambda: VisualOdometry(SMALL), outputs.append, print, live=False, queue_size=2)
    worker.start()
    for f in list(urban)[:3]:
        worker.submit(FrameItem(f, "cam", time.monotonic_ns()), timeout=30)
    # (a service's coroutine polls this) Both counts are read on the worker thread, between two frames:
    # the frame still queued may be tracked after the call, so len(outputs) is not read here.
    counts = worker.call_soon(lambda vo: (len(vo.graph.frames), len(outputs)))
    failing = worker.call_soon(lambda vo: 1 / 0)
    tracked, published = counts.result(timeout=30)
    assert tracked == published > 0  # every frame tracked before the call was published before it
    with pytest.raises(ZeroDivisionError):
        failing.result(timeout=30)
    assert worker.reset_soon("test").result(timeout=30) is None and worker.stats["resets"] == 1
    worker.stop()
    with pytest.raises(RuntimeError, match="not running"):
        worker.call_soon(lambda vo: None)


def test_a_live_worker_with_pipelined_mapping_gives_the_batch_runs_poses(urban):
    """Live at camera rate (no frame dropped), pipelined mapping gives what a batch run of the same
    frames gives, and the map is published after each optimisation is written back."""
    from dataclasses import replace

    cfg = replace(SMALL, mapping_schedule="pipelined", flow_threads=1)
    batch = VisualOdometry(cfg)
    for f in urban:
        batch.track(f)
    expected = batch.finish().T_world_cam
    outputs, mapped = [], []
    worker = VoWorker(lambda: VisualOdometry(cfg), outputs.append, print, live=True, queue_size=len(urban),
                      on_mapped=lambda vo: mapped.append(vo.mapping_runs))
    worker.start()
    for f in urban:
        worker.submit(FrameItem(f, "cam", time.monotonic_ns()))
        time.sleep(0.01)
    assert worker.wait_idle(timeout=120)
    worker.stop()
    assert worker.stats["dropped"] == 0 and len(outputs) == len(urban)
    assert np.array_equal(worker.vo.finish().T_world_cam, expected)
    assert mapped and mapped == sorted(set(mapped))  # once per run written back, in order


def test_a_live_worker_whose_tracker_waits_holds_the_warmups_frames(urban):
    """With frontend.max_mapping_lag the tracker waits for the warm-up's optimisation: a live queue
    then holds up to warmup_queue_size frames instead of dropping them (a gap there ruins the
    warm-up); without the bound the queue keeps its size. The waiting tracker's warm-up gets its
    first looks taken ahead (by the worker's mapper, or by track() before the next frame; that lag -1
    takes none: test_vo.py)."""
    from dataclasses import replace

    frames = list(urban)[:30]

    def drops(lag: int) -> tuple[int, int, int]:
        cfg = replace(SMALL, max_mapping_lag=lag)
        outputs = []
        worker = VoWorker(lambda: VisualOdometry(cfg, background_mapping=True), outputs.append, print, live=True,
                          queue_size=2, warmup_queue_size=len(frames), background_mapping=True)
        worker.start()
        for f in frames:  # (a burst: far faster than the tracker)
            worker.submit(FrameItem(f, "cam", time.monotonic_ns()))
        assert worker.wait_idle(timeout=120)
        worker.stop()
        return worker.stats["dropped"], len(outputs), worker.vo.operator.looks_taken

    dropped, tracked, looks_taken = drops(0)
    assert (dropped, tracked) == (0, len(frames)) and looks_taken > 0
    dropped, tracked, looks_taken = drops(-1)
    assert dropped > 0 and dropped + tracked == len(frames)  # (dropping, it never starts a warm-up)


def test_a_live_worker_that_falls_behind_stops_waiting_for_the_mapper_instead_of_dropping(urban):
    """The live default (frontend.max_mapping_lag 0) runs tracker and mapper in turn, for the offline
    map; when frames queue up after the warm-up anyway, the worker lifts the wait once (warned,
    counted) and holds the queued frames while the tracker, no longer waiting, catches up."""
    assert SMALL.max_mapping_lag == 0
    frames = list(urban)
    outputs, warnings = [], []
    worker = VoWorker(lambda: VisualOdometry(SMALL, background_mapping=True), outputs.append, warnings.append,
                      live=True, queue_size=2, warmup_queue_size=len(frames), background_mapping=True)
    worker.start()
    sent = 0
    while not worker.vo.initialized:  # (one frame at a time: the warm-up at camera pace)
        worker.submit(FrameItem(frames[sent], "cam", time.monotonic_ns()))
        sent += 1
        assert worker.wait_idle(timeout=60)
    assert worker.vo.waits_for_mapper and worker.stats["mapping_wait_lifted"] == 0
    burst = frames[sent:sent + DRAIN_CHECK_FRAMES - 2]  # (far faster than tracking and mapping in turn,
    for f in burst:  # and too short for the held queue's drain check)
        worker.submit(FrameItem(f, "cam", time.monotonic_ns()))
    assert worker.wait_idle(timeout=120)
    worker.stop()
    assert worker.stats["mapping_wait_lifted"] == 1 and not worker.vo.waits_for_mapper
    assert worker.stats["dropped"] == 0 and len(outputs) == sent + len(burst)
    assert len([w for w in warnings if "max_mapping_lag" in w]) == 1


def test_a_hold_that_does_not_drain_lifts_the_wait_then_thins_the_backlog(urban):
    """A live queue that stays full (here: a worker not yet started) first lifts the wait for the
    mapper, then, the held queue not draining either, thins it out (every other frame): a node that
    cannot keep up gets a bounded latency, not a growing one, and short gaps, not one long one."""
    frames = list(urban)
    vo = VisualOdometry(SMALL, background_mapping=True)
    k = 0
    while not vo.initialized:  # (warmed up by hand: track, then map what it queued)
        vo.track(frames[k])
        k += 1
        while vo.has_pending:
            vo.map_pending()
    warnings = []
    worker = VoWorker(lambda: vo, lambda out: None, warnings.append, live=True, queue_size=2,
                      warmup_queue_size=30, background_mapping=True)
    sent = frames[k:k + 2 * DRAIN_CHECK_FRAMES]
    assert len(sent) == 2 * DRAIN_CHECK_FRAMES
    for f in sent:
        worker.submit(FrameItem(f, "cam", time.monotonic_ns()))
    assert worker.stats["mapping_wait_lifted"] == 1 and not vo.waits_for_mapper and len(warnings) == 1
    queued = [item.frame.index for item in worker._queue]
    assert worker.stats["dropped"] > 0 and worker.stats["dropped"] + len(queued) == len(sent)
    # thinned, not cut back to the newest queue_size frames: short gaps, up to the newest frame
    assert len(queued) > 2 and max(np.diff(queued)) <= 4 and queued[-1] == sent[-1].index
    worker.stop(drain=False)
