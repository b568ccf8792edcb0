"""The compiled BA (backend/dba.py on backend/ba_kernels.py) against the straightforward torch
reference (test/backend/reference_dba.py) on windows captured from real runs: the warm-up, the
sliding window, the motion filter's motion-only BA, the depth and depth-scale priors, and the
final global BA. Poses and depths agree to 1e-6 relative."""
from dataclasses import replace

import numpy as np
import pytest
import torch

import sginit_ros.backend.ba_round as ba_round_module
import sginit_ros.frontend.motion_filter as motion_filter_module
from sginit_ros.backend import ba_kernels
from sginit_ros.backend.dba import dense_ba, induced_flow_of_edges, log_depth_information
from sginit_ros.config import SginitConfig, from_flat
from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.engine import build_vo
from sginit_ros.geometry.projective import pixel_grid, project_edges
from sginit_ros.priors.api import Priors
from sginit_ros.priors.checkpoint import PriorsMeta, new_checkpoint
from test.backend.reference_dba import dense_ba as reference_ba
from test.backend.reference_dba import log_depth_information as reference_information

TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def captured():
    """Every dense_ba call of three short runs: (label, args, kwargs)."""
    torch.manual_seed(0)
    priors = Priors(new_checkpoint(PriorsMeta(height=64, width=192)))
    src = list(SyntheticSource("turns", frames=22, seed=5, size=(96, 320)))
    base = {"frontend.image_height": 96, "frontend.image_width": 320, "frontend.warmup_keyframes": 4,
            "frontend.window_keyframes": 6}
    runs = {"default": {"init.mode": "default", "frontend.final_global_ba": True},
            "priors": {"init.mode": "sginit", "frontend.depth_prior_weight": 0.1, "frontend.depth_scale_weight": 1.0}}
    calls = []
    for label, flat in runs.items():
        vo = build_vo(from_flat({**base, **flat}, base=SginitConfig()), priors)

        def spy(*args, **kwargs):
            calls.append((label, args, kwargs))
            return dense_ba(*args, **kwargs)

        ba_round_module.dense_ba, motion_filter_module.dense_ba = spy, spy
        try:
            for f in src:
                vo.track(f)
            vo.refine_globally()
        finally:
            ba_round_module.dense_ba = motion_filter_module.dense_ba = dense_ba
    return calls


def _kind(args, kwargs):
    params = args[8] if len(args) > 8 else kwargs.get("params")
    if params.motion_only:
        return "motion_only"
    prior = args[9] if len(args) > 9 else kwargs.get("prior")
    scale = args[10] if len(args) > 10 else kwargs.get("scale_prior")
    if scale is not None and params.scale_weight > 0:
        return "scale_prior"
    if prior is not None and params.prior_weight > 0:
        return "depth_prior"
    return "global_ba" if params.lm == 1e-5 else "window"


def test_the_captured_windows_cover_every_kind_of_step(captured):
    kinds = {_kind(a, k) for _, a, k in captured}
    assert kinds == {"motion_only", "window", "depth_prior", "scale_prior", "global_ba"}, kinds


def test_compiled_steps_match_the_reference_on_captured_windows(captured):
    for label, args, kwargs in captured:
        G, d, report = dense_ba(*args, **kwargs)
        G_ref, d_ref, report_ref = reference_ba(*args, **kwargs)
        kind = _kind(args, kwargs)
        assert report.iterations == report_ref.iterations and report.rejected_steps == report_ref.rejected_steps
        assert float((G - G_ref).abs().max()) <= TOLERANCE * max(1.0, float(G_ref.abs().max())), (label, kind)
        assert float(((d - d_ref).abs() / d_ref.abs()).max()) <= TOLERANCE, (label, kind)
        assert report.cost_after == pytest.approx(report_ref.cost_after, rel=TOLERANCE, abs=1e-12), (label, kind)


def test_a_two_thread_step_gives_the_one_thread_numbers_to_the_last_bit(captured, monkeypatch):
    """BAParams.threads 2 (batch runs): a step's linearisation and costs split by depth map."""
    import sginit_ros.backend.dba as dba_module

    pool = dba_module.helper_thread()
    handed = []  # the kernels given to the second thread

    class Counting:
        def submit(self, fn, *a):
            handed.append(fn)
            return pool.submit(fn, *a)

    monkeypatch.setattr(dba_module, "helper_thread", lambda: Counting())
    split = 0
    for label, args, kwargs in captured:
        params = args[8] if len(args) > 8 else kwargs["params"]
        if params.motion_only:
            continue

        def run(threads):
            a, k = list(args), dict(kwargs)
            if len(a) > 8:
                a[8] = replace(params, threads=threads)
            else:
                k["params"] = replace(params, threads=threads)
            return dense_ba(*a, **k)

        one = run(1)
        assert handed == []  # (one thread: nothing handed over)
        two = run(2)
        assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1]), (label, _kind(args, kwargs))
        assert one[2].cost_after == two[2].cost_after and one[2].iterations == two[2].iterations
        if args[1].shape[0] >= 2:  # (windows of two maps or more: the split ran, both kernels)
            assert {f.__name__ for f in handed} == {"linearize_maps", "edge_costs"}, (label, _kind(args, kwargs))
            split += 1
        handed.clear()
    assert split >= 10


def test_induced_flow_and_depth_information_match_the_reference(captured):
    for _, args, _ in captured[:12]:
        G, disp, K, ii, jj, _, weights = args[:7]
        grid = pixel_grid(*disp.shape[1:])
        want = (project_edges(G[ii], G[jj], disp[ii], K, grid).coords - grid).numpy().astype(np.float32)
        assert np.abs(induced_flow_of_edges(G, disp, K, ii, jj) - want).max() < 1e-4
        info, info_ref = log_depth_information(G, disp, K, ii, jj, weights), reference_information(
            G, disp, K, ii, jj, weights)
        assert torch.allclose(info, info_ref, rtol=1e-9, atol=1e-12)


def test_the_kernels_are_compiled_once_per_install():
    """numba's on-disk cache: compiling writes an index per kernel that later processes load."""
    import subprocess
    import sys
    from pathlib import Path

    out = subprocess.run([sys.executable, "-m", "sginit_ros.backend.ba_kernels"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "compiled (or loaded from numba's cache)" in out.stdout
    cache = Path(ba_kernels.__file__).parent / "__pycache__"
    indexed = {p.name.split(".")[1].split("-")[0] for p in cache.glob("ba_kernels.*.nbi")}
    assert {"linearize_maps", "schur_complement", "back_substitute", "edge_costs", "induced_coords"} <= indexed
