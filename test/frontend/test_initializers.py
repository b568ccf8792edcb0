"""SG-Init modes build from a priors checkpoint and start keyframes from the priors."""
import numpy as np
import pytest
import torch

from sginit_ros.backend.dba import ScalePrior, log_depth_information
from sginit_ros.backend.scale import observed_prior_scale
from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.data.frame import DataError, resize_frame
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.engine import build_vo
from sginit_ros.frontend.map_depth_start import affine_scaled, splat_inverse_depth
from sginit_ros.modes import INIT_MODES as MODE_TABLE
from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint
from test.frontend.mapper_thread import track_with_mapper_thread


@pytest.fixture(scope="module")
def priors():
    torch.manual_seed(0)
    return Priors(new_checkpoint(PriorsMeta(height=64, width=192)))


def _cfg(mode, path=""):
    return from_flat({"init.mode": mode, "init.priors_path": path, "frontend.image_height": 96,
                      "frontend.image_width": 320, "frontend.warmup_keyframes": 3,
                      "frontend.window_keyframes": 4}, base=SginitConfig())


def test_prior_modes_default_to_the_shipped_checkpoint_and_unknown_modes_are_rejected(monkeypatch, tmp_path):
    from sginit_ros.engine import load_priors
    from sginit_ros.priors import shipped

    if shipped.DEFAULT_PRIORS.is_file():
        assert load_priors(_cfg("sginit")).meta == Priors.from_file(shipped.DEFAULT_PRIORS).meta
    monkeypatch.setattr(shipped, "DEFAULT_PRIORS", tmp_path / "absent.pt")  # an install without it
    with pytest.raises(DataError, match="needs a priors checkpoint"):
        build_vo(_cfg("sginit"))
    with pytest.raises(Exception, match="init.mode"):
        _cfg("magic")


PRIOR_MODES = sorted(m.name for m in MODE_TABLE.values() if m.needs_priors and m.bundle_adjustment)


@pytest.mark.parametrize("mode", PRIOR_MODES)
def test_keyframes_start_from_the_priors(mode, priors):
    src = SyntheticSource("urban", frames=12, seed=7, size=(96, 320))
    # the pure priors: no two-view rotation in place of PoseNet's (tested below)
    vo = build_vo(from_flat({"frontend.two_view_rotation": False}, base=_cfg(mode)), priors)
    first = vo.track(src[0])
    # the engine hands the priors the colour frame at its working size
    colour = [resize_frame(f, vo.size).image for f in src]
    expected = priors.inv_depth(colour[0], size=vo.grid_hw)[0, 0].double().numpy()
    if MODE_TABLE[mode].use_depth:
        assert np.allclose(vo.keyframes[0].disp.numpy(), expected, atol=1e-6)
    else:
        assert np.allclose(vo.keyframes[0].disp.numpy(), 1.0)
    for f in list(src)[1:]:
        r = vo.track(f)
        assert np.isfinite(r.T_world_cam).all()
        if len(vo.keyframes) == 2 and r.is_keyframe and MODE_TABLE[mode].use_pose:
            # before the warm-up optimisation: the second keyframe sits where PoseNet's
            # frame-to-frame motion, chained since the first keyframe, puts it
            k0, k1 = vo.keyframes[0], vo.keyframes[1]
            T_01 = torch.eye(4, dtype=torch.float64)
            for n in range(k1.frame_index):
                T_01 = T_01 @ priors.relative_pose(colour[n], colour[n + 1])[0]
            assert torch.allclose(k1.G, torch.linalg.inv(T_01) @ k0.G, atol=1e-6)
            assert k1.prior_step == pytest.approx(float(torch.linalg.norm(T_01[:3, 3])))
    assert first.is_keyframe and len(vo.finish().T_world_cam) == len(src)


def test_sginit_prepares_each_frame_for_the_networks_once(priors, monkeypatch):
    """DepthNet takes the input PoseNet's observe() prepared for a keyframe's frame (the same
    tensor), not a second resize of it; the first keyframe's depth stays DepthNet's of that frame."""
    src = SyntheticSource("urban", frames=8, seed=7, size=(96, 320))
    prepared = []
    prepare = priors.prepare
    # (a prepared tensor passed back in is taken as it is: count the images)
    monkeypatch.setattr(priors, "prepare",
                        lambda images: prepared.append(not isinstance(images, torch.Tensor)) or prepare(images))
    vo = build_vo(_cfg("sginit"), priors)
    for f in src:
        vo.track(f)
    assert len(vo.keyframes) >= 3 and sum(prepared) == len(src)
    colour = resize_frame(src[0], vo.size).image
    expected = priors.inv_depth(colour, size=vo.grid_hw)[0, 0].double().numpy()
    assert np.allclose(vo.keyframes[0].prior_disp.numpy(), expected, atol=1e-6)


def test_posenet_only_chains_every_frame(priors):
    src = SyntheticSource("urban", frames=5, seed=7, size=(96, 320))
    odo = build_vo(_cfg("posenet_only"), priors)
    poses = [odo.track(f).T_world_cam for f in src]
    traj = odo.finish()
    assert np.allclose(poses[0], np.eye(4)) and traj.T_world_cam.shape == (5, 4, 4)
    step = priors.relative_pose(resize_frame(src[1], (96, 320)).image, resize_frame(src[2], (96, 320)).image)[0].numpy()
    assert np.allclose(np.linalg.inv(poses[1]) @ poses[2], step, atol=1e-5)


def test_run_vo_takes_posenet_only(priors):
    # `sginit run --init posenet_only` once stopped at the final global BA step, which this mode lacks
    from sginit_ros.pipeline import run_vo

    src = SyntheticSource("urban", frames=4, seed=7, size=(96, 320))
    odo, traj, timing, statuses = run_vo(src, _cfg("posenet_only"), vo=build_vo(_cfg("posenet_only"), priors))
    assert traj.T_world_cam.shape == (4, 4, 4) and timing["frames"] == 4 and statuses == {"tracking": 4}


def test_sginit_motion_filter_starts_from_the_prior_induced_flow(priors):
    src = SyntheticSource("urban", frames=12, seed=7, size=(96, 320))
    vo = build_vo(_cfg("sginit"), priors)
    calls = []
    original = vo.initializer.flow_guess
    vo.initializer.flow_guess = lambda *a: calls.append(1) or original(*a)
    for f in src:
        vo.track(f)
    assert vo.initialized and calls, "the motion filter never asked the priors for a flow guess"
    history = [vo.keyframes[k] for k in vo.active]
    assert original(history[-1], history, vo.K_ba).shape == (*vo.grid_hw, 2)


@pytest.mark.parametrize("min_px", [0.0, 1e3])
def test_the_motion_filter_starts_from_the_priors_flow_only_where_it_is_long(priors, min_px):
    src = SyntheticSource("urban", frames=14, seed=7, size=(96, 320))
    vo = build_vo(from_flat({"frontend.flow_guess_min_px": min_px}, base=_cfg("sginit")), priors)
    started, original = [], vo.motion.measure

    def measure(key_image, image, init):
        if vo.initialized and vo.motion.count == 0:  # (the first frame after a keyframe: no own flow yet)
            started.append(init is not None)
        return original(key_image, image, init)

    vo.motion.measure = measure
    for f in src:
        vo.track(f)
    assert started and set(started) == {min_px == 0.0}


@pytest.mark.parametrize("in_warmup", [False, True])
def test_warmup_flow_guess_asks_the_priors_before_the_map_is_initialised(priors, in_warmup):
    src = SyntheticSource("urban", frames=6, seed=7, size=(96, 320))
    cfg = from_flat({"frontend.warmup_flow_guess": in_warmup}, base=_cfg("sginit"))
    vo = build_vo(cfg, priors)
    calls = []
    original = vo.initializer.flow_guess
    vo.initializer.flow_guess = lambda *a: calls.append(vo.initialized) or original(*a)
    for f in src:
        vo.track(f)
    assert bool(calls) == in_warmup and not any(calls)  # (only warm-up calls in 6 frames)


def test_depth_prior_residual_pulls_keyframe_depth_towards_depthnet(priors):
    src = list(SyntheticSource("urban", frames=14, seed=7, size=(96, 320)))

    def gap(weight):
        cfg = from_flat({"frontend.depth_prior_weight": weight}, base=_cfg("sginit"))
        vo = build_vo(cfg, priors)
        for f in src:
            vo.track(f)
        kfs = [k for k in vo.keyframes.values() if k.disp_prior is not None]
        if weight == 0:
            assert not kfs  # no prior is kept when the residual is off
            kfs = list(vo.keyframes.values())
            return float(np.mean([(k.disp - k.prior_disp).abs().mean() for k in kfs]))
        assert len(kfs) == len(vo.keyframes) >= 4
        return float(np.mean([(k.disp - k.disp_prior).abs().mean() for k in kfs]))

    free, pulled = gap(0.0), gap(1e6)
    assert pulled < 0.2 * free, (free, pulled)


def test_the_depth_scale_prior_holds_keyframes_at_the_warmups_ratio(priors, monkeypatch):
    """Off before the warm-up has set the map's scale against DepthNet's; after it, every window
    BA pulls each keyframe's information-weighted log(map / DepthNet) toward that ratio."""
    import sginit_ros.backend.ba_round as rounds_module

    src = list(SyntheticSource("urban", frames=24, seed=7, size=(96, 320)))

    def window_ratios(weight):
        calls = []
        real = rounds_module.dense_ba

        def spy(G, disp, K, ii, jj, targets, weights, fixed, params, prior=None, scale_prior=None):
            out = real(G, disp, K, ii, jj, targets, weights, fixed, params, prior, scale_prior)
            calls.append((scale_prior, G, disp, out, K, ii, jj, weights))
            return out

        monkeypatch.setattr(rounds_module, "dense_ba", spy)  # (the window's rounds, not the motion filter's)
        # (the plain warm-up: the shares below were measured with it)
        vo = build_vo(from_flat({"frontend.depth_scale_weight": weight, "frontend.warmup_depth_scale": False},
                                base=_cfg("sginit")), priors)
        for f in src:
            vo.track(f)
        monkeypatch.undo()
        return vo, calls

    vo, calls = window_ratios(0.0)
    assert vo.scale.warmup_prior_scale is None and all(c[0] is None for c in calls)
    vo, calls = window_ratios(1e3)
    ref = vo.scale.warmup_prior_scale
    assert ref is not None and 0 < ref < float("inf")
    assert calls[0][0] is None  # the warm-up
    held = [c for c in calls if c[0] is not None]
    assert len(held) >= 3
    shares = []
    for scale_prior, G, disp, (_, disp_out, report), K, ii, jj, weights in held:
        # (the BA weighs pixels by the information at its start)
        term = ScalePrior.build(scale_prior, log_depth_information(G, disp, K, ii, jj, weights), 1.0)
        has = term.u.sum(1) > 0
        before, after = (float(term.mean_log_ratio(d)[has].abs().max()) for d in (disp, disp_out))
        shares.append(after / before)
    # How much of the gap a window closes depends on the flows it competes with (on this
    # random-weight DepthNet: 0.04-0.44 of it left, median 0.10; with the weight at 1e-3 instead
    # 0.67-1.9, median 1.0): every window is pulled, and most of them nearly all the way.
    assert max(shares) < 0.5 and float(np.median(shares)) < 0.2, shares


@pytest.mark.parametrize("gain, from_warmup", [(0.0, True), (0.5, False), (0.5, True)])
def test_the_scale_anchor_undoes_its_gains_share_of_the_windows_drift(priors, gain, from_warmup, monkeypatch):
    """The warm-up, where its steps were searched to DepthNet's scale (frontend.warmup_depth_scale),
    else the first window without warm-up keyframes, sets the map/DepthNet ratio to hold; after each
    later window BA the map is rescaled (a similarity: no flow changes) so that its ratio moves
    `gain` of the way back to it. Off at gain 0."""
    src = list(SyntheticSource("urban", frames=30, seed=7, size=(96, 320)))
    vo = build_vo(from_flat({"frontend.scale_anchor_gain": gain, "frontend.warmup_depth_scale": from_warmup},
                            base=_cfg("sginit")), priors)
    rounds, logs, setters = [], [], []
    import sginit_ros.backend.mapper as mapper_module

    real_round, real_optimize = mapper_module.ba_round, vo.mapper.optimize

    def spy_round(G, disp, K, ii, jj, *args, **kwargs):
        out = real_round(G, disp, K, ii, jj, *args, **kwargs)
        rounds.append((out[0], out[1], out[2], ii, jj))
        return out

    def spy_optimize(job):
        result = real_optimize(job)
        G, disp = result.G, result.disp
        if job.sets_anchor:
            assert job.warmup == from_warmup and job.prior_scale is not None
            if not job.warmup:
                assert job.ids[0] > vo.scale.warmup_last_id  # no warm-up keyframe left in the window
            setters.append(job.prior_scale)
        if job.warmup:
            return result
        assert (job.depthnet is None) == (gain == 0)
        G_ba, disp_ba, tw, ii, jj = rounds[-1]
        if job.scale_target is None:  # nothing to hold yet: the BA's result as it is
            assert torch.equal(G, G_ba) and torch.equal(disp, disp_ba)
        else:
            # Both measured with the information the BA's result gives: a similarity leaves every
            # flow as it is, but the projection's fixed near limit (MIN_DEPTH map units) is not
            # scale-free, so re-measuring after it can flip a few pixels' validity (CPU-dependent)
            term = ScalePrior.build(job.depthnet, log_depth_information(G_ba, disp_ba, vo.K_ba, ii, jj, tw), 1.0)
            has = term.u.sum(1) > 0
            before, after = (float(torch.exp(term.mean_log_ratio(d)[has].median())) for d in (disp_ba, disp))
            assert before == pytest.approx(observed_prior_scale(job.depthnet, G_ba, disp_ba, tw, ii, jj, vo.K_ba),
                                           rel=1e-12)
            logs.append((np.log(before / job.scale_target), np.log(after / job.scale_target)))
            # (the oldest camera, the centre of the similarity, stays where the BA put it)
            assert torch.allclose(G[0], G_ba[0], atol=1e-12)
        return result

    monkeypatch.setattr(mapper_module, "ba_round", spy_round)
    vo.mapper.optimize = spy_optimize
    for f in src:
        vo.track(f)
    assert vo.initialized
    if gain == 0:
        assert vo.scale.anchor_scale is None and not logs and not setters
        return
    assert len(setters) == 1 and vo.scale.anchor_scale == setters[0]
    assert len(logs) >= 2
    before, after = np.array(logs).T
    assert np.abs(before).max() > 1e-3  # the BA did move the window's scale
    assert np.allclose(after, (1 - gain) * before, atol=1e-9)


def test_priors_are_rescaled_to_the_map_over_recent_keyframes():
    from types import SimpleNamespace

    from sginit_ros.frontend.initializers import depth_scale, translation_scale
    from sginit_ros.geometry.lie import se3_inv

    def kf(x, disp, prior_disp, step):
        T = torch.eye(4, dtype=torch.float64)
        T[0, 3] = x  # camera centre along x in the map
        return SimpleNamespace(G=se3_inv(T), disp=torch.full((2, 3), disp, dtype=torch.float64),
                               prior_disp=torch.full((2, 3), prior_disp, dtype=torch.float64), prior_step=step)

    # the BA has stretched the map: steps of 2 where PoseNet said 0.5, inverse depth halved
    history = [kf(2.0 * n, 0.5, 1.0, 0.5) for n in range(5)]
    assert translation_scale(history) == pytest.approx(4.0)
    assert depth_scale(history) == pytest.approx(0.5)
    # nothing to compare with yet: the priors' own scale
    assert translation_scale(history[:1]) == 1.0
    assert depth_scale([SimpleNamespace(prior_disp=None)]) == 1.0
    # a static keyframe (PoseNet step 0) is left out rather than dividing by zero
    history[2].prior_step = 0.0
    assert translation_scale(history) == pytest.approx(4.0)


def test_default_cv_keeps_its_constant_velocity_pose_instead_of_the_two_view_guess():
    src = SyntheticSource("urban", frames=10, seed=7, size=(96, 320))
    starts = {}
    for mode in ("default", "default_cv"):
        cfg = from_flat({"frontend.warmup_keyframes": 50, "frontend.window_keyframes": 50},
                        base=_cfg(mode))  # no BA: initial poses only
        vo = build_vo(cfg)
        for f in src:
            vo.track(f)
        kfs = [vo.keyframes[k] for k in sorted(vo.keyframes)]
        assert len(kfs) >= 3
        starts[mode] = kfs
    # constant velocity from a standing start stays put; the default's two-view guess moves
    eye = torch.eye(4, dtype=torch.float64)
    assert all(torch.allclose(k.G, eye) for k in starts["default_cv"])
    assert not all(torch.allclose(k.G, eye) for k in starts["default"])


def test_two_view_rotation_keeps_posenet_translation_and_replaces_its_rotation(priors):
    src = SyntheticSource("turns", frames=12, seed=7, size=(96, 320))
    vo = build_vo(_cfg("sginit"), priors)
    colour = [resize_frame(f, vo.size).image for f in src]
    for f in src:
        vo.track(f)
        if len(vo.keyframes) == 2:
            break
    k0, k1 = vo.keyframes[0], vo.keyframes[1]
    T_01 = torch.eye(4, dtype=torch.float64)
    for n in range(k1.frame_index):
        T_01 = T_01 @ priors.relative_pose(colour[n], colour[n + 1])[0]
    T_10 = k1.G @ torch.linalg.inv(k0.G)  # what the keyframe started from (before any BA)
    assert torch.allclose(T_10[:3, 3], torch.linalg.inv(T_01)[:3, 3], atol=1e-9)
    assert not torch.allclose(T_10[:3, :3], torch.linalg.inv(T_01)[:3, :3], atol=1e-4)


@pytest.mark.parametrize("mode, configured, gain", [("sginit", -1.0, 0.05), ("depth_only", -1.0, 0.0),
                                                    ("sginit_warmup_only", -1.0, 0.0), ("default", -1.0, 0.0),
                                                    ("depth_only", 0.3, 0.3), ("sginit", 0.0, 0.0)])
def test_auto_scale_anchor_is_on_for_sginit_only(priors, mode, configured, gain):
    cfg = from_flat({"frontend.scale_anchor_gain": configured}, base=_cfg(mode))
    assert build_vo(cfg, priors if mode != "default" else None).cfg.scale_anchor_gain == gain


@pytest.mark.parametrize("mode, uses_chain", [("default_cv", True), ("sginit", False)])
def test_new_edges_start_from_the_chained_flow_unless_posenet_gave_the_pose(priors, mode, uses_chain):
    """Only a PoseNet pose is good enough to start a new edge's DIS from the flow it induces;
    default_cv's constant-velocity pose is not (it keeps the chained motion-filter flow)."""
    src = SyntheticSource("urban", frames=10, seed=7, size=(96, 320))
    vo = build_vo(_cfg(mode), priors if mode == "sginit" else None)
    asked = []
    chain = vo.graph.chain_flow
    vo.graph.chain_flow = lambda i, j: asked.append((i, j)) or chain(i, j)
    for f in src:
        vo.track(f)
    assert vo.initialized
    assert bool(asked) == uses_chain


def _run_until_a_keyframe_waits(vo, src, monkeypatch, priors):
    """Track src until the map is initialised and a later keyframe waits for the mapper; returns the
    DepthNet calls made by then after the warm-up and the waiting keyframes."""
    calls = []
    original = priors.inv_depth
    monkeypatch.setattr(priors, "inv_depth", lambda *a, **k: calls.append(1) or original(*a, **k))
    frames = iter(src)
    while not vo.initialized:
        vo.track(next(frames))
        vo.map_pending()
    calls.clear()
    while not vo.has_pending:
        vo.track(next(frames))
    return calls, [vo.keyframes[k] for k in vo.graph.pending]


def test_background_mapping_defers_depthnet_to_the_mapper(priors, monkeypatch):
    """frontend.defer_depth_prior (default): after the warm-up DepthNet (the slow prior) waits for
    map_pending(); the keyframe then starts from it as in line."""
    src = SyntheticSource("urban", frames=40, seed=7, size=(96, 320))
    vo = build_vo(_cfg("sginit"), priors, background_mapping=True)
    calls, waiting = _run_until_a_keyframe_waits(vo, src, monkeypatch, priors)
    assert not calls and waiting
    assert all(k.depth_input is not None and k.prior_disp is None for k in waiting)
    image = waiting[0].depth_input
    assert vo.map_pending() and len(calls) == len(waiting)
    assert all(k.depth_input is None and k.prior_disp is not None for k in waiting)
    expected = priors.inv_depth(image, size=vo.grid_hw)[0, 0].double()
    assert torch.allclose(waiting[0].prior_disp, expected, atol=1e-6)


def test_background_mapping_runs_depthnet_in_track_unless_deferred(priors, monkeypatch):
    src = SyntheticSource("urban", frames=40, seed=7, size=(96, 320))
    vo = build_vo(from_flat({"frontend.defer_depth_prior": False}, base=_cfg("sginit")), priors,
                  background_mapping=True)
    calls, waiting = _run_until_a_keyframe_waits(vo, src, monkeypatch, priors)
    assert waiting and len(calls) >= len(waiting)
    assert all(k.depth_input is None and k.prior_disp is not None for k in waiting)


@pytest.mark.parametrize("map_start, defer", [(False, False), (True, False), (True, True)])
def test_map_depth_start_keeps_the_maps_depth_where_the_last_keyframe_lands(monkeypatch, map_start, defer):
    """frontend.map_depth_start: a keyframe after the warm-up starts from the last keyframe's map depth
    where that lands in its view, elsewhere from DepthNet mapped onto it by a scale and a shift, whether
    DepthNet ran in track() or on the mapper; without the option, from DepthNet at one ratio. (The
    shipped priors: an untrained DepthNet's shape does not follow the map's, and the fit then keeps
    DepthNet's start.)"""
    from sginit_ros.priors import shipped

    priors = Priors.from_file(shipped.DEFAULT_PRIORS)
    src = SyntheticSource("urban", frames=40, seed=7, size=(96, 320))
    cfg = from_flat({"frontend.map_depth_start": map_start, "frontend.defer_depth_prior": defer}, base=_cfg("sginit"))
    vo = build_vo(cfg, priors, background_mapping=True)
    kf = _run_until_a_keyframe_waits(vo, src, monkeypatch, priors)[1][0]
    if defer:
        vo.mapper.run_depth_priors(vo.K_ba)
    last = vo.graph.keyframes_before(kf.id)[-1]
    splat = splat_inverse_depth(last.disp.numpy(), (kf.G @ torch.linalg.inv(last.G)).numpy(), vo.K_ba.numpy())
    hit = splat > 0
    assert 0.3 < hit.mean() < 1
    ratio = (kf.disp / kf.prior_disp).numpy()
    if not map_start:
        assert np.allclose(ratio, ratio.flat[0]) and not np.allclose(kf.disp.numpy()[hit], splat[hit])
        return
    assert np.array_equal(kf.disp.numpy()[hit], splat[hit])
    prior = kf.prior_disp.double().numpy()
    fill = affine_scaled(prior, splat)
    assert fill is not None and np.allclose(kf.disp.numpy()[~hit], fill[~hit].astype(np.float32))
    assert not np.allclose(ratio[~hit], ratio[~hit].flat[0], rtol=1e-3)  # a shift, not one ratio


@pytest.mark.parametrize("mode, preset", [("default", "ultrafast"), ("default_cv", "ultrafast"), ("sginit", "medium"),
                                          ("sginit_warmup_only", "ultrafast"), ("depth_only", "ultrafast"),
                                          ("pose_only", "ultrafast")])
def test_auto_motion_filter_preset_is_medium_for_sginit_only(priors, mode, preset):
    vo = build_vo(_cfg(mode), None if mode.startswith("default") else priors)
    assert vo.cfg.motion_filter_preset == vo.motion.preset == preset
    cfg = _cfg(mode)
    cfg.frontend.motion_filter_preset = "fast"  # an explicit preset wins
    assert build_vo(cfg, None if mode.startswith("default") else priors).motion.preset == "fast"


@pytest.mark.parametrize("defer, depth_scale, map_start", [(True, False, False), (False, False, False),
                                                       (True, True, False), (True, False, True)])
def test_a_tracker_waiting_for_the_mapper_gives_sginits_in_line_map(priors, defer, depth_scale, map_start):
    """frontend.max_mapping_lag 0 with SG-Init: a mapper thread, DepthNet deferred to it or not,
    the warm-up's first looks taken ahead by it (with frontend.warmup_depth_scale from the steps
    rescaled so far; with frontend.map_depth_start the keyframes' depth from the map), and still the
    in-line run's map to the last bit."""
    src = SyntheticSource("urban", frames=24, seed=7, size=(96, 320))
    base = from_flat({"frontend.warmup_depth_scale": depth_scale, "frontend.map_depth_start": map_start},
                     base=_cfg("sginit"))
    inline = build_vo(base, priors)
    for f in src:
        inline.track(f)
    vo = build_vo(from_flat({"frontend.max_mapping_lag": 0, "frontend.defer_depth_prior": defer}, base=base),
                  priors, background_mapping=True)
    assert not track_with_mapper_thread(vo, src)[1]
    assert vo.mapping_runs >= 2 and vo.mapping_wait_timeouts == 0 and vo.operator.looks_taken > 0
    assert np.array_equal(vo.finish().T_world_cam, inline.finish().T_world_cam)
