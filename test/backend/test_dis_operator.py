"""The DIS update operator: its cache (which edges re-run DIS when the estimate moves) and its flow."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.config import DIS_PRESETS
from sginit_ros.backend.dis_operator import DisFlowOperator, DisParams
from sginit_ros.geometry.flow import full_grid, make_dis
from test.frontend.true_flow import true_flow, visible

EDGES = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2)]


@pytest.fixture(scope="module")
def images():
    src = SyntheticSource("urban", frames=8, seed=102, size=(96, 320))
    return {k: cv2.cvtColor(src[2 * k].image, cv2.COLOR_RGB2GRAY) for k in range(4)}


def test_every_preset_the_config_accepts_builds_its_own_dis():
    """The config validates preset names without OpenCV; each must map to a distinct DIS setting."""
    finest = {name: make_dis(name).getFinestScale() for name in DIS_PRESETS}
    iterations = {name: make_dis(name).getGradientDescentIterations() for name in DIS_PRESETS}
    assert len(set(zip(finest.values(), iterations.values()))) == len(DIS_PRESETS)
    with pytest.raises(ValueError, match="unknown DIS preset"):
        make_dis("slow")


@pytest.mark.parametrize("window, pairs_recomputed", [(0, 3), (2, 2)])
def test_recompute_window_keeps_older_edges_cached(images, window, pairs_recomputed):
    op = DisFlowOperator(8, DisParams(recompute_window=window))
    induced = np.zeros((len(EDGES), 12, 40, 2), np.float32)
    first, _ = op.targets(images, EDGES, induced)
    assert op.flow_calls == 6  # one forward and one backward DIS per pair of opposite edges
    moved = induced + 1.0  # every edge's estimate moved 1 BA px: past the recompute threshold
    again, _ = op.targets(images, EDGES, moved)
    assert op.flow_calls == 6 + 2 * pairs_recomputed
    for e, (i, j) in enumerate(EDGES):
        settled = window > 0 and max(i, j) < 2  # older than the newest two keyframes (2 and 3)
        assert np.array_equal(again[e], first[e]) == settled, (i, j)


def test_prewarp_reads_large_flows_from_a_short_start_without_the_short_bias():
    src = SyntheticSource("urban", frames=16, seed=1, size=(192, 640))
    a, b = 10, 14  # four frames apart: flows of 10-80 px, zoomed and sheared patches
    grey = [cv2.cvtColor(src[i].image, cv2.COLOR_RGB2GRAY) for i in (a, b)]
    xy = true_flow(src.depth(a), src.K, np.linalg.inv(src.gt_poses[b]) @ src.gt_poses[a])
    truth = xy - full_grid(192, 640)
    mask = visible(src, a, b) & (cv2.cornerMinEigenVal(grey[0], 7, 3) > 1e-4)  # textured: flow is measurable
    start = 0.95 * truth  # an estimate 5% short, as a shrinking map induces
    kept = start.copy()
    errors, along = {}, {}
    for prewarp in (False, True):
        flow = DisFlowOperator(8, DisParams(prewarp=prewarp))._flow(grey[0], grey[1], start, prewarp)
        errors[prewarp] = float(np.median(np.linalg.norm(flow - truth, axis=-1)[mask]))
        big = mask & (np.linalg.norm(truth, axis=-1) > 20)  # along the true flow, where it is large
        along[prewarp] = float(np.median((flow[big] * truth[big]).sum(-1) / (truth[big] ** 2).sum(-1)))
    assert np.array_equal(start, kept)  # (OpenCV's calc writes into its flow argument: never the caller's)
    # measured: median error 0.83 -> 0.27 px, along the flow 0.965 -> 0.997 of the true length
    assert errors[True] < 0.4 < errors[False], errors
    assert abs(along[True] - 1) < 0.01 and along[False] < 0.98, along


def test_first_look_runs_plain_dis_and_recomputes_measure_the_residual(images):
    """A new edge's start is not yet checked: its first DIS is plain (warping by a poor start
    did worse on the 16 drives); a recompute starts from the BA's estimate and prewarps."""
    induced = np.full((len(EDGES), 12, 40, 2), 0.5, np.float32)  # a start 4 px off: warping by it changes DIS
    ops = {prewarp: DisFlowOperator(8, DisParams(prewarp=prewarp)) for prewarp in (False, True)}
    first = {p: op.targets(images, EDGES, induced)[0] for p, op in ops.items()}
    assert np.array_equal(first[True], first[False])
    moved = induced + 1.0
    again = {p: op.targets(images, EDGES, moved)[0] for p, op in ops.items()}
    assert not np.allclose(again[True], again[False], atol=1e-3)


def test_the_residual_preset_measures_only_the_prewarped_looks(images):
    """frontend.flow_residual_preset: first looks keep the main preset, recomputes use the cheaper one."""
    induced = np.full((len(EDGES), 12, 40, 2), 0.5, np.float32)
    ops = {rp: DisFlowOperator(8, DisParams(residual_preset=rp)) for rp in ("", "ultrafast")}
    first = {rp: op.targets(images, EDGES, induced)[0] for rp, op in ops.items()}
    assert np.array_equal(first[""], first["ultrafast"])
    again = {rp: op.targets(images, EDGES, induced + 1.0)[0] for rp, op in ops.items()}
    assert not np.allclose(again[""], again["ultrafast"], atol=1e-3)
    with pytest.raises(ValueError, match="unknown DIS preset"):
        DisFlowOperator(8, DisParams(residual_preset="slow"))


def test_remeasure_runs_every_edge_prewarped_and_leaves_the_cache_alone(images):
    """The final global BA's measurement: every edge afresh from the estimate, prewarped like a
    window recompute, while the window's cache keeps what it had."""
    induced = np.full((len(EDGES), 12, 40, 2), 0.5, np.float32)
    op = DisFlowOperator(8)
    window_first, _ = op.targets(images, EDGES, induced)
    cached = {k: v[1].copy() for k, v in op._cache.items()}
    calls = op.flow_calls
    fresh, weights = op.remeasure(images, EDGES, induced)  # an estimate the cache has seen: no recompute there
    assert op.flow_calls == calls + len(EDGES)  # one DIS per edge, both directions per pair
    assert {k: v[1] for k, v in op._cache.items()}.keys() == cached.keys()
    assert all(np.array_equal(op._cache[k][1], v) for k, v in cached.items())
    assert (weights > 0).any()
    # prewarped (the window's first look is plain DIS from the same start): a different measurement
    assert not np.allclose(fresh, window_first, atol=1e-3)
    assert np.array_equal(fresh, DisFlowOperator(8).remeasure(images, EDGES, induced)[0])  # deterministic


@pytest.mark.parametrize("edges", [EDGES, EDGES[:2]], ids=["three pairs", "one pair"])
def test_threads_give_the_numbers_of_one_thread(images, edges):
    """Several pairs spread over the threads; a lone pair's two directions run at once."""
    induced = np.full((len(edges), 12, 40, 2), 0.5, np.float32)
    induced[::2] += np.arange(len(edges) // 2, dtype=np.float32)[:, None, None, None]  # each pair its own start
    serial, threaded = DisFlowOperator(8, DisParams(threads=1)), DisFlowOperator(8, DisParams(threads=2))
    for op in (serial, threaded):  # a first look, then a prewarped recompute
        op.targets(images, edges, induced)
    one = serial.targets(images, edges, induced + 1.0)
    two = threaded.targets(images, edges, induced + 1.0)
    assert threaded.flow_calls == serial.flow_calls == 4 * (len(edges) // 2)
    for a, b in zip(one, two):
        assert np.array_equal(a, b)
    assert not np.array_equal(one[0][0], one[0][1])  # (the edges differ: an order mix-up would show)


def test_remeasure_keeps_a_cached_look_only_when_it_started_near_the_estimate(images):
    """The global BA's first round: an edge the window measured from nearly this start keeps
    that measurement; one whose induced flow has moved since is measured afresh."""
    induced = np.full((len(EDGES), 12, 40, 2), 0.5, np.float32)
    op = DisFlowOperator(8)
    window, _ = op.targets(images, EDGES, induced)
    now = induced.copy()
    now[2:4] += 0.3  # pair (1, 2) moved 0.3 BA px; the others 0.01
    now[:2] += 0.01
    now[4:] += 0.01
    calls = op.flow_calls
    reused, _ = op.remeasure(images, EDGES, now, reuse_px=0.2)
    assert op.flow_calls == calls + 2  # only the moved pair
    for e in range(len(EDGES)):
        assert np.array_equal(reused[e], window[e]) == (e not in (2, 3)), e
    fresh, _ = op.remeasure(images, EDGES, now)  # reuse_px 0: every edge afresh
    assert op.flow_calls == calls + 2 + len(EDGES)
    assert np.array_equal(fresh[2:4], reused[2:4]) and not np.array_equal(fresh[:2], reused[:2])


def test_remeasure_holds_one_jobs_full_resolution_starts_at_a_time(images):
    """A global BA remeasures hundreds of edges: their full-resolution starts are made when each job
    runs, not all before the first (which held about 200 MB at once in a 185-keyframe global BA at
    192x640: its tracemalloc peak fell from 426 to 231 MB)."""
    import tracemalloc

    many = {k: images[k % 4] for k in range(81)}
    edges = [e for k in range(80) for e in ((k, k + 1), (k + 1, k))]
    induced = np.full((len(edges), 12, 40, 2), 0.5, np.float32)
    op = DisFlowOperator(8, DisParams(threads=1))
    op.remeasure(many, edges[:2], induced[:2])  # (DIS objects and the like made once)
    tracemalloc.start()
    try:
        op.remeasure(many, edges, induced)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    all_starts = len(edges) * images[0].size * 2 * 4  # every edge's float32 start flow at once
    assert peak < all_starts / 4, (peak, all_starts)


def test_looks_taken_ahead_are_the_first_looks_when_the_start_is_the_same(images):
    """look_ahead (a warm-up being collected) measures first looks early; the next targets() takes
    each pair whose start is exactly the same, bit for bit what it would have measured, and
    measures afresh (as a first look) the pairs whose start moved at all; the rest are dropped."""
    induced = np.full((len(EDGES), 12, 40, 2), 0.5, np.float32)
    induced[2:4] += 0.25  # (each pair its own start)
    fresh = DisFlowOperator(8)
    expected = fresh.targets(images, EDGES, induced)
    op = DisFlowOperator(8)
    op.look_ahead(images, EDGES[:4], induced[:4])  # (the first three keyframes' edges)
    assert op.flow_calls == 4
    moved = induced.copy()
    moved[3, 0, 0, 0] += 1e-6  # the pair (2, 1) / (1, 2): its reverse edge's start moved a little
    got = op.targets(images, EDGES, moved)
    assert op.looks_taken == 2 and op.flow_calls == 4 + 4 and not op._ahead
    for a, b in zip(got, expected):
        assert np.array_equal(a[:2], b[:2]) and np.array_equal(a[4:], b[4:])
    again = DisFlowOperator(8).targets(images, EDGES, moved)  # (the moved pair: a first look from its start)
    assert all(np.array_equal(a[2:4], b[2:4]) for a, b in zip(got, again))
    op.look_ahead(images, EDGES, induced)  # (looks the cache holds are not taken again)
    assert op.flow_calls == 8
