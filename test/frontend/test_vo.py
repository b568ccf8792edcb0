"""The VO facade on rendered drives and on awkward input."""
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from sginit_ros.config import FrontendConfig
from sginit_ros.data.frame import Frame
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.eval.trajectory_metrics import trajectory_errors
from sginit_ros.backend.global_ba import refine_globally
from sginit_ros.backend.mapper import Mapper
from sginit_ros.backend.scale import path_length, scaled_about_first
from sginit_ros.frontend.types import Status
from sginit_ros.frontend.vo import VisualOdometry
from sginit_ros.geometry.lie import se3_exp
from sginit_ros.geometry.projective import induced_flow
from test.frontend.mapper_thread import track_with_mapper_thread

SMALL = FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2)
# background mapping driven by hand: a tracker that waited for the mapper (the default) would wait
# MAPPER_WAIT_S for every frame the test tracks while keyframes wait
BY_HAND = replace(SMALL, max_mapping_lag=-1)


@pytest.fixture(scope="module")
def urban():
    return SyntheticSource("urban", frames=40, seed=101, size=(96, 320), cached_frames=None)  # (read many times)


@pytest.fixture(scope="module")
def plain_run(urban):
    """The default engine over the whole drive, once for the tests that only read it."""
    vo = VisualOdometry(SMALL)
    return vo, [vo.track(f) for f in urban]


def test_short_urban_run_within_bound(urban, plain_run):
    vo, results = plain_run
    assert len(results) == len(urban) and results[-1].status == Status.TRACKING
    traj = vo.finish()
    assert traj.T_world_cam.shape == (len(urban), 4, 4) and np.isfinite(traj.T_world_cam).all()
    assert traj.is_keyframe.sum() >= SMALL.warmup_keyframes
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    # Stated bound for this short default-init run at 96x320: ATE-dagger under 8% of the
    # path (measured 4.2% in this build; a camera that never moves scores ~30%). The
    # engine's accuracy targets (issue 4) are measured by bench/, not here.
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err
    frozen = trajectory_errors(urban.gt_poses, np.tile(np.eye(4), (len(urban), 1, 1)) + 1e-9 *
                               np.random.default_rng(0).standard_normal((len(urban), 4, 4)))
    assert err["ate_sim3"] < 0.7 * frozen["ate_sim3"]


def test_static_camera_makes_no_keyframes_and_stays_put(urban):
    vo = VisualOdometry(SMALL)
    f = urban[0]
    for k in range(6):
        r = vo.track(Frame(f.image, f.stamp_ns + k * 100_000_000, f.K, k))
        assert np.isfinite(r.T_world_cam).all()
    traj = vo.finish()
    assert traj.is_keyframe.sum() == 1
    assert np.abs(traj.T_world_cam[:, :3, 3]).max() < 1e-6


def test_black_frame_and_size_change_do_not_crash(urban):
    vo = VisualOdometry(SMALL)
    frames = list(urban)[:20]
    for k, f in enumerate(frames):
        if k == 12:
            f = Frame(np.zeros_like(f.image), f.stamp_ns, f.K, f.index)
        if k >= 15:  # the camera now delivers twice the size: resized, K scaled, same camera
            big = np.repeat(np.repeat(f.image, 2, 0), 2, 1)
            K = f.K.copy()
            K[:2] *= 2
            K[:2, 2] += 0.5
            f = Frame(big, f.stamp_ns, K, f.index)
        r = vo.track(f)
        assert np.isfinite(r.T_world_cam).all()
    traj = vo.finish()
    assert len(traj.T_world_cam) == 20 and np.isfinite(traj.T_world_cam).all()
    steps = np.linalg.norm(np.diff(traj.T_world_cam[:, :3, 3], axis=0), axis=1)
    assert steps.max() < 20 * np.median(steps[steps > 0]) + 1e-9  # no jump from the bad frames


def test_intrinsics_change_starts_a_new_session(urban):
    vo = VisualOdometry(SMALL)
    for f in list(urban)[:10]:
        vo.track(f)
    f = urban[10]
    K = f.K.copy()
    K[0, 0] *= 1.5
    r = vo.track(Frame(f.image, f.stamp_ns, K, f.index))
    assert any("intrinsics changed" in n for n in r.notes)
    assert np.isfinite(vo.finish().T_world_cam).all()


def test_retired_keyframes_keep_compact_copies(urban):
    """A retired keyframe must not keep the window's stacked BA tensors alive (memory growth
    on long runs): its pose and depth own just their own storage, and its image is gone."""
    vo = VisualOdometry(FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2, window_keyframes=8))
    for f in urban:
        vo.track(f)
    retired = [kf for kid, kf in vo.keyframes.items() if kid not in vo.active]
    assert retired, "the drive should retire keyframes from an 8-keyframe window"
    for kf in retired:
        assert kf.image is None
        for t in (kf.G, kf.disp):
            assert t.untyped_storage().nbytes() == t.numel() * t.element_size()
    # without keep_retired_depth (vo_node) they keep their pose only; the poses do not change
    lean = VisualOdometry(FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2, window_keyframes=8),
                          keep_retired_depth=False)
    for f in urban:
        lean.track(f)
    assert all(kf.disp is None for kid, kf in lean.keyframes.items() if kid not in lean.active)
    assert sorted(lean.keyframe_depths()) == sorted(lean.keyframes[k].frame_index for k in lean.active)
    np.testing.assert_array_equal(lean.finish().T_world_cam, vo.finish().T_world_cam)


def test_chained_flow_is_never_a_keyframes_stored_array(urban):
    """A caller may write into the chain it gets (OpenCV's DIS writes into its initial flow):
    the motion-filter flow a keyframe keeps must not change with it."""
    vo = VisualOdometry(SMALL)
    for f in list(urban)[:20]:
        vo.track(f)
    a, b = vo.active[-2:]
    stored = vo.keyframes[b].flow_from_prev
    kept = stored.copy()
    chain = vo.graph.chain_flow(a, b)
    assert np.array_equal(chain, kept)
    chain += 5.0
    assert np.array_equal(stored, kept)


def test_final_global_ba_lowers_the_cost_and_keeps_the_gauge_and_the_scale(urban):
    cfg = FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2, final_global_ba=True)
    vo = VisualOdometry(cfg)
    for f in urban:
        vo.track(f)
    before = vo.finish().T_world_cam  # (every keyframe optimised, whatever the schedule)
    ids = sorted(vo.keyframes)
    first = vo.keyframes[ids[0]].G.clone()
    length = path_length(torch.stack([vo.keyframes[k].G for k in ids]))
    told = []
    report = vo.refine_globally(log=told.append)
    assert report is not None and report.iterations > 0
    assert len(told) == cfg.global_ba_rounds and "round 3/3" in told[-1]  # (progress on long runs)
    assert report.cost_after < report.cost_before  # the window's estimate is not the global optimum
    after = vo.finish().T_world_cam
    assert np.isfinite(after).all() and not np.allclose(after, before)
    assert torch.equal(vo.keyframes[ids[0]].G, first)  # the gauge
    assert path_length(torch.stack([vo.keyframes[k].G for k in ids])) == pytest.approx(length, rel=1e-9)
    gt = urban.gt_poses
    assert trajectory_errors(gt, after)["ate_sim3"] < 1.2 * trajectory_errors(gt, before)["ate_sim3"]


def test_scaling_the_map_about_the_first_camera_keeps_every_flow():
    G = torch.stack([se3_exp(torch.tensor(xi, dtype=torch.float64)) for xi in
                     ([0.1, -0.2, 0.3, 0.05, 0.1, -0.02], [0.5, 0.1, -0.4, -0.03, 0.2, 0.1], [0.9, 0.3, 0.2, 0.1, -0.1, 0.3])])
    # a fixed draw with every point in front of all three cameras: the projection's near-depth clamp
    # is absolute, so a point behind or near a camera is not scale-free (one draw in seven here has one)
    disp = torch.rand(3, 6, 8, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) + 0.2
    K = torch.tensor([5.0, 5.0, 4.0, 3.0], dtype=torch.float64)
    G2, disp2 = scaled_about_first(G, disp, 2.5)
    assert torch.allclose(G2[0], G[0]) and torch.allclose(G2[:, :3, :3], G[:, :3, :3])
    assert path_length(G2) == pytest.approx(2.5 * path_length(G))
    for i, j in ((0, 1), (1, 2), (2, 0)):
        assert torch.allclose(induced_flow(G[i:i + 1], G[j:j + 1], disp[i:i + 1], K),
                              induced_flow(G2[i:i + 1], G2[j:j + 1], disp2[i:i + 1], K), atol=1e-9)


def test_retired_keyframes_keep_their_image_only_within_the_global_ba_reach(urban, plain_run):
    def retired_with_image(cfg, keep_depth=True):
        if cfg == SMALL and keep_depth:
            vo = plain_run[0]
        else:
            vo = VisualOdometry(cfg, keep_retired_depth=keep_depth)
            for f in urban:
                vo.track(f)
        retired = sorted(k for k in vo.keyframes if k not in vo.active)
        assert len(retired) >= 3
        return [k for k in retired if vo.keyframes[k].image is not None], retired, vo

    kept, _, plain = retired_with_image(SMALL)
    assert kept == [] and plain.refine_globally() is None  # off by default: nothing kept for it
    assert not any(k in edge for k in plain.keyframes if k not in plain.active for edge in plain.operator._cache)
    kept, retired, vo = retired_with_image(replace(SMALL, final_global_ba=True, global_ba_keyframes=2))
    assert kept == retired[-2:]
    # the operator's last looks at their edges stay too (the global BA's first round may keep them)
    cached = {k for edge in vo.operator._cache for k in edge}
    assert set(kept) <= cached and not cached & (set(retired) - set(kept))
    # live (vo_node, no keyframes.npz): those within reach keep image and depth, the older ones neither
    kept, retired, live = retired_with_image(replace(SMALL, final_global_ba=True, global_ba_keyframes=2),
                                             keep_depth=False)
    assert kept == retired[-2:]
    assert all(live.keyframes[k].disp is not None for k in kept)
    assert all(live.keyframes[k].disp is None for k in retired[:-2])
    # the retired ones it kept are refined with the active window (a reach past the window)
    reach = replace(live.cfg, global_ba_keyframes=len(live.active) + len(kept))
    before = {k: live.keyframes[k].G.clone() for k in kept}
    assert refine_globally(live.graph, live.operator, reach, live.K_ba) is not None
    assert torch.equal(live.keyframes[kept[0]].G, before[kept[0]])  # the oldest holds the gauge
    assert all(not torch.equal(live.keyframes[k].G, before[k]) for k in kept[1:])


def test_background_mapping_queues_keyframes_for_the_mapper(urban):
    """background_mapping: track() stops before the BA and map_pending() (from any thread)
    optimises what queued up; every frame still gets a pose and the map stays accurate."""
    vo = VisualOdometry(BY_HAND, background_mapping=True)
    frames = list(urban)
    n = 0
    while len(vo.active) < SMALL.warmup_keyframes + 2:  # no mapper yet: the warm-up waits
        vo.track(frames[n])
        n += 1
    assert not vo.initialized and vo.has_pending
    assert vo.map_pending() and vo.initialized and not vo.has_pending
    results, errors = track_with_mapper_thread(vo, frames[n:])
    assert not errors
    assert all(np.isfinite(r.T_world_cam).all() for r in results)
    traj = vo.finish()
    assert not vo.has_pending and traj.T_world_cam.shape == (len(urban), 4, 4)
    R = torch.stack([kf.G[:3, :3] for kf in vo.keyframes.values()])
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-9)
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err  # the in-line run's bound


class _SlowOperator:
    """The real DIS operator with a pause before each measurement: a mapper that lags."""

    def __init__(self, pause_s: float):
        from sginit_ros.backend.dis_operator import DisFlowOperator

        self.inner, self.pause_s = DisFlowOperator(SMALL.ba_downsample), pause_s

    def targets(self, *args, **kwargs):
        time.sleep(self.pause_s)
        return self.inner.targets(*args, **kwargs)

    def forget(self, kid):
        self.inner.forget(kid)


def test_pipelined_mapping_gives_the_same_poses_however_long_the_mapper_takes(urban):
    """The pipelined schedule: keyframe k's optimisation runs beside the tracker and is written back
    when k+1 is made; the poses do not depend on the timing (a lagging mapper, a lagging tracker),
    the map stays as accurate as in line, and every keyframe is optimised by the end."""
    cfg = replace(SMALL, mapping_schedule="pipelined", flow_threads=1)
    frames = list(urban)

    in_flight = []  # (after each frame: was an optimisation running beside the tracker?)

    def run(mapper_pause: float, tracker_pause: float):
        vo = VisualOdometry(cfg, operator=_SlowOperator(mapper_pause))
        results = []
        for f in frames:
            results.append(vo.track(f))
            in_flight.append(bool(vo.graph.optimizing))
            time.sleep(tracker_pause)
        return vo, results, vo.finish()

    vo, results, traj = run(0.0, 0.0)
    assert sum(in_flight) >= 3  # (the mapping does run beside the tracker, not in line)
    slow_mapper, slow_tracker = run(0.03, 0.0), run(0.0, 0.03)
    for other in (slow_mapper, slow_tracker):
        assert [r.is_keyframe for r in other[1]] == [r.is_keyframe for r in results]
        assert np.array_equal(np.stack([r.T_world_cam for r in other[1]]), np.stack([r.T_world_cam for r in results]))
        assert np.array_equal(other[2].T_world_cam, traj.T_world_cam)
    assert vo.pipelined and vo.mapping_runs >= 3 and not vo.graph.pending and not vo.graph.optimizing
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err  # the in-line run's bound
    assert not VisualOdometry(cfg, background_mapping=True).pipelined  # (a caller's background mapping wins)


def test_keyframes_added_during_a_mapping_run_follow_the_optimised_window(urban):
    """A keyframe the frontend adds while the mapper optimises keeps its pose relative to
    the newest optimised keyframe (it was placed against that keyframe's old pose)."""
    vo = VisualOdometry(BY_HAND, background_mapping=True)
    frames = iter(urban)
    while not vo.has_pending or len(vo.active) < SMALL.warmup_keyframes:
        vo.track(next(frames))
    vo.map_pending()
    while not vo.has_pending:
        vo.track(next(frames))
    job = vo.mapper.plan(vo.K_ba)  # the mapper's snapshot ...
    while len(vo.active) == len(job.ids):  # ... then the frontend adds a keyframe
        vo.track(next(frames))
    late = vo.keyframes[vo.active[-1]]
    newest = vo.keyframes[job.ids[-1]]
    relative = late.G @ torch.linalg.inv(newest.G)
    G_before = newest.G.clone()
    vo.mapper.apply(job, vo.mapper.optimize(job))
    assert not torch.allclose(newest.G, G_before)  # the window moved ...
    assert torch.allclose(late.G @ torch.linalg.inv(newest.G), relative, atol=1e-9)  # ... and took it along
    assert vo.has_pending  # the late keyframe waits for the next run


def _lagging_mapper(urban, cfg, lag: int):
    """A background-mapping VO after its warm-up with `lag` keyframes queued behind the mapper."""
    vo = VisualOdometry(cfg, background_mapping=True)
    frames = iter(urban)
    while not vo.initialized:
        vo.track(next(frames))
        vo.map_pending()
    while len(vo.graph.pending) < lag:
        vo.track(next(frames))
    return vo


def test_a_lagging_mapper_optimises_one_keyframe_per_round_as_in_line(urban):
    """With frontend.max_pending_keyframes above 1, queued keyframes are optimised one per window
    round, the newer ones outside the window as if not yet made; the window's retirements count
    only the planned keyframes."""
    cfg = replace(BY_HAND, window_keyframes=SMALL.warmup_keyframes, max_pending_keyframes=3)
    vo = _lagging_mapper(urban, cfg, lag=3)
    queued = list(vo.graph.pending)
    job = vo.mapper.plan(vo.K_ba)
    assert job.ids[-1] == queued[0] and not set(queued[1:]) & set(job.ids)
    assert len(job.ids) == cfg.window_keyframes and vo.graph.pending == queued[1:]
    assert any(queued[0] in e for e in job.edges)  # (connected: its edges were made in this plan)
    vo.mapper.apply(job, vo.mapper.optimize(job))
    assert vo.map_pending() and vo.graph.pending == queued[2:]
    traj = vo.finish()
    assert not vo.has_pending and np.isfinite(traj.T_world_cam).all()


def test_a_mapper_too_far_behind_takes_every_queued_keyframe_at_once(urban):
    vo = _lagging_mapper(urban, BY_HAND, lag=2)  # (the default, 1: the schedule before one-by-one mapping)
    queued = list(vo.graph.pending)
    job = vo.mapper.plan(vo.K_ba)
    assert job.ids[-len(queued):] == queued and not vo.graph.pending


def test_a_tracker_that_waits_for_the_mapper_gives_the_in_line_map(urban):
    """frontend.max_mapping_lag: track() waits while more keyframes are in the mapper's hands; at 0
    the map is the in-line run's to the last bit, however slow the mapper; at 1 the mapper stays
    at most one keyframe behind."""
    inline = VisualOdometry(SMALL, operator=_SlowOperator(0.0))  # (the same operator settings)
    for f in urban:
        inline.track(f)
    expected = inline.finish()
    serial = VisualOdometry(replace(SMALL, max_mapping_lag=0), operator=_SlowOperator(0.01), background_mapping=True)
    assert serial.waits_for_mapper
    assert not VisualOdometry(replace(SMALL, max_mapping_lag=-1), background_mapping=True).waits_for_mapper
    track_with_mapper_thread(serial, urban)
    traj = serial.finish()
    assert np.array_equal(traj.is_keyframe, expected.is_keyframe)
    assert np.array_equal(traj.T_world_cam, expected.T_world_cam) and serial.mapping_wait_timeouts == 0

    def backlogs(lag):
        seen = []

        def after_track(vo):
            # the warm-up mapped before the tracker goes on (else a fast tracker may end the drive first)
            while not vo.initialized and vo.mapper.backlog and not vo.mapper.failed:
                time.sleep(0.005)
            if vo.initialized:
                seen.append(vo.mapper.backlog)

        vo = VisualOdometry(replace(SMALL, max_mapping_lag=lag, max_pending_keyframes=8),
                            operator=_SlowOperator(0.03), background_mapping=True)
        track_with_mapper_thread(vo, urban, after_track)
        return seen

    # (after the warm-up: at most one waited when the frame came, and the frame may add one)
    assert 1 <= max(backlogs(1)) <= 2
    assert max(backlogs(-1)) > 2  # (without the bound this mapper falls behind)


def test_a_failed_mapping_run_does_not_leave_the_tracker_waiting(urban, monkeypatch):
    class FailingOperator(_SlowOperator):
        def targets(self, *args, **kwargs):
            raise RuntimeError("mapper failure")

    import sginit_ros.frontend.vo as vo_module

    monkeypatch.setattr(vo_module, "MAPPER_WAIT_S", 2.0)  # (a wait the failure did not end runs into this)
    vo = VisualOdometry(replace(SMALL, max_mapping_lag=0), operator=FailingOperator(0.0), background_mapping=True)
    results, errors = track_with_mapper_thread(vo, urban)
    assert len(results) == len(urban) and errors and vo.mapper.failed
    assert vo.mapping_wait_timeouts == 0  # (the failure ended the wait, not the timeout)


def test_the_warmups_first_looks_taken_ahead_leave_the_map_as_it_was(urban, monkeypatch):
    """While a warm-up is collected, map_pending() measures the first looks at the edges among the
    keyframes so far (Mapper.look_ahead); the warm-up's first round takes them instead, so its
    optimisation measures less and the map is the same to the last bit, with no look made twice.
    Live, only where the tracker waits for the mapper (else the timing would decide what is done)."""
    def run():
        vo, warmup_calls = VisualOdometry(SMALL), None
        for f in urban:
            calls, initialized = vo.operator.flow_calls, vo.initialized
            vo.track(f)
            if vo.initialized and not initialized:
                warmup_calls = vo.operator.flow_calls - calls
        return vo, warmup_calls

    ahead, ahead_warmup = run()
    assert ahead.operator.looks_taken > 0
    never = VisualOdometry(replace(SMALL, max_mapping_lag=-1), background_mapping=True)
    track_with_mapper_thread(never, urban)
    assert never.initialized and never.operator.looks_taken == 0
    monkeypatch.setattr(Mapper, "look_ahead", lambda self, K_ba: None)
    plain, plain_warmup = run()
    assert np.array_equal(ahead.finish().T_world_cam, plain.finish().T_world_cam)
    assert ahead.operator.flow_calls == plain.operator.flow_calls and ahead_warmup < plain_warmup


def test_redundant_keyframes_are_removed_and_their_frames_keep_a_pose(urban, plain_run):
    cfg = FrontendConfig(image_height=96, image_width=320, motion_threshold=1.2, keyframe_removal_px=2.0)
    vo = VisualOdometry(cfg)  # (removes 4 of 15 keyframes on this drive)
    results = [vo.track(f) for f in urban]
    graph = vo.graph
    assert graph.removed_keyframes > 0
    assert all(i in vo.keyframes and j in vo.keyframes for i, j in graph.edges)
    assert all(int(k) in vo.keyframes for k in graph.frames.view("keyframe_id"))
    assert all(any(k in e for e in graph.edges) for k in vo.active)  # the graph stays connected
    traj = vo.finish()
    kf_frames = {r.index for r in results if r.is_keyframe}
    assert traj.T_world_cam.shape == (len(urban), 4, 4) and np.isfinite(traj.T_world_cam).all()
    assert traj.is_keyframe.sum() == len(kf_frames) - graph.removed_keyframes
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err
    assert plain_run[0].graph.removed_keyframes == 0


def _warmup_keyframes(results):
    """The frames made keyframes before the map was initialised."""
    return [r.index for r in results if r.is_keyframe and r.status != Status.TRACKING]


def _keyframe_gaps_after_warmup(results):
    """Frame gaps between the keyframes made once the map was initialised."""
    frames = [r.index for r in results if r.is_keyframe and r.status == Status.TRACKING]
    return np.diff(frames[1:])  # (the first is the warm-up's last keyframe)


def test_min_keyframe_gap_caps_the_keyframe_rate_after_the_warmup(urban, plain_run):
    plain = _keyframe_gaps_after_warmup(plain_run[1])
    assert plain.min() < 3  # (this drive asks for keyframes closer than that)
    vo = VisualOdometry(replace(SMALL, min_keyframe_gap=3))
    capped = _keyframe_gaps_after_warmup([vo.track(f) for f in urban])
    assert len(capped) >= 3 and capped.min() >= 3
    traj = vo.finish()
    assert np.isfinite(traj.T_world_cam).all()
    err = trajectory_errors(urban.gt_poses, traj.T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err


def test_a_wider_threshold_after_the_warmup_spaces_only_the_mapped_keyframes(urban, plain_run):
    """frontend.mapped_motion_threshold: the warm-up's keyframes stay where motion_threshold puts them
    (fast motion needs them dense), the later ones come at wider baselines."""
    vo = VisualOdometry(replace(SMALL, mapped_motion_threshold=2.0))
    wide = [vo.track(f) for f in urban]
    assert _warmup_keyframes(wide) == _warmup_keyframes(plain_run[1])
    plain_gaps, wide_gaps = _keyframe_gaps_after_warmup(plain_run[1]), _keyframe_gaps_after_warmup(wide)
    assert len(wide_gaps) >= 3 and len(wide_gaps) < len(plain_gaps)
    assert np.median(wide_gaps) > np.median(plain_gaps), (plain_gaps, wide_gaps)
    err = trajectory_errors(urban.gt_poses, vo.finish().T_world_cam)
    assert err["ate_sim3"] < 0.08 * err["path_length_m"], err


def test_a_mapping_run_planned_before_a_reset_is_dropped(urban):
    vo = VisualOdometry(BY_HAND, background_mapping=True)
    frames = iter(urban)
    while not vo.has_pending:
        vo.track(next(frames))
    mapper = vo.mapper  # (a mapper thread's, planned before the reset)
    job = mapper.plan(vo.K_ba)
    result = mapper.optimize(job)
    vo.reset()
    assert mapper.apply(job, result) == "stale"
    assert not vo.keyframes and not vo.initialized and not vo.has_pending


def _warmup_with_true_depth(src, step_scale: float):
    """A VO holding src's first warm-up keyframes with their true inverse depth as the depth
    prior and every step's translation multiplied by step_scale; plus the true steps."""
    import cv2
    from dataclasses import replace

    vo = VisualOdometry(replace(SMALL, warmup_depth_scale=True))
    for f in src:
        vo.track(f)
        if len(vo.active) == 4:
            break
    assert not vo.initialized
    kfs = [vo.keyframes[k] for k in vo.active]
    T_c0_w = np.linalg.inv(src.gt_poses[kfs[0].frame_index])
    truth = [torch.from_numpy(np.linalg.inv(T_c0_w @ src.gt_poses[k.frame_index])) for k in kfs]  # world->cam
    h, w = vo.grid_hw
    for kf, G in zip(kfs, truth):
        depth = src.depth(kf.frame_index)
        inv = np.divide(1.0, depth, out=np.zeros_like(depth), where=depth > 0)  # (0: no surface)
        inv = cv2.resize(inv.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        kf.disp = kf.prior_disp = torch.from_numpy(inv).double()
    kfs[0].G = truth[0].clone()
    for a, b, Ga, Gb in zip(kfs[:-1], kfs[1:], truth[:-1], truth[1:]):
        T = Gb @ torch.linalg.inv(Ga)
        T[:3, 3] *= step_scale
        b.G = T @ a.G
    return vo, kfs, truth


def test_warmup_steps_take_the_depth_priors_scale(urban):
    # PoseNet's steps read short at speed: against the true depth, the warm-up's halved steps come back
    vo, kfs, truth = _warmup_with_true_depth(urban, 0.5)
    factor = vo.scale.warmup_poses_to_depth_scale(kfs, vo.K_ba, vo.s)
    assert 1.8 < factor < 2.2
    for a, b, Ga, Gb in zip(kfs[:-1], kfs[1:], truth[:-1], truth[1:]):
        got = float(torch.linalg.norm((b.G @ torch.linalg.inv(a.G))[:3, 3]))
        want = float(torch.linalg.norm((Gb @ torch.linalg.inv(Ga))[:3, 3]))
        assert got == pytest.approx(want, rel=0.12)
    # directions and rotations stay as they were
    assert torch.allclose(kfs[-1].G[:3, :3], truth[-1][:3, :3], atol=1e-9)


def test_warmup_scale_needs_a_depth_prior(urban):
    vo, kfs, _ = _warmup_with_true_depth(urban, 0.5)
    kfs[1].prior_disp = None
    before = [kf.G.clone() for kf in kfs]
    assert vo.scale.warmup_poses_to_depth_scale(kfs, vo.K_ba, vo.s) is None
    assert all(torch.equal(kf.G, G) for kf, G in zip(kfs, before))


def test_warmup_steps_stay_where_the_images_cannot_tell():
    # on low texture most pixels match at any step length: the search must not run to its shortest
    # factor (a median of whole grey levels did: 0.25, a map four times too deep)
    lowtexture = SyntheticSource("lowtexture", frames=40, seed=101, size=(96, 320))
    vo, kfs, _ = _warmup_with_true_depth(lowtexture, 1.0)
    factor = vo.scale.warmup_poses_to_depth_scale(kfs, vo.K_ba, vo.s)
    assert 0.8 < factor < 1.25
