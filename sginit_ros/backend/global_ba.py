"""DROID-style final global BA over the current session's newest keyframes: a denser graph
than the window's (every pair up to global_ba_edge_radius apart), each edge's flow measured
afresh by the update operator from the window's estimate. The extra edges tie each step's
length to more than one neighbour, which the window's chain cannot."""
from __future__ import annotations

import torch

from sginit_ros.allocator import release_free_memory
from sginit_ros.backend.ba_round import ba_round
from sginit_ros.backend.dba import BAParams, BAReport
from sginit_ros.backend.scale import path_length, scaled_about_first
from sginit_ros.config import FrontendConfig
from sginit_ros.frontend.keyframe_graph import KeyframeGraph, band_pairs


def refine_globally(graph: KeyframeGraph, operator, cfg: FrontendConfig, K_ba: torch.Tensor,
                    log=None) -> BAReport | None:
    """Refine the session's newest global_ba_keyframes in place (the caller holds the map's lock);
    global_ba_rounds rounds, the oldest pose fixed and the path length kept. Returns the last
    round's report, or None when there is nothing to refine. log(str): told of each round."""
    ids = sorted(k for k, kf in graph.keyframes.items()
                 if kf.session == graph.session and kf.disp is not None and kf.image is not None)
    ids = ids[-cfg.global_ba_keyframes:]
    if not graph.initialized or len(ids) < 3:
        if log:
            log(f"final global BA: skipped, the map is not initialised ({len(ids)} keyframes)")
        return None
    # the tracking's freed heap goes back first: the global BA's largest arrays are mapped afresh
    # (allocator.MMAP_THRESHOLD_BYTES) and could not reuse it, so it would add to the peak
    release_free_memory()
    pairs = band_pairs(len(ids), cfg.global_ba_edge_radius)
    edges = [(ids[n], ids[m]) for n, m in pairs]
    ii, jj = torch.tensor([n for n, _ in pairs]), torch.tensor([m for _, m in pairs])
    images = {k: graph.keyframes[k].image for k in ids}
    G = torch.stack([graph.keyframes[k].G for k in ids]).double()
    disp = torch.stack([graph.keyframes[k].disp for k in ids]).double()
    # Only the oldest pose is fixed: a second fixed one would impose the warm-up's first step
    # length on the whole graph. The damping holds the scale; the path length is restored after
    # the last round.
    fixed = torch.zeros(len(ids), dtype=torch.bool)
    fixed[0] = True
    length_before = path_length(G)
    # DROID's backend damping (lm 1e-5, ep 1e-2): the window's ep 0.1 crawls along the weak
    # scale-drift direction of a long graph
    params = BAParams(iterations=cfg.global_ba_iterations, lm=1e-5, ep=1e-2, prior_weight=0.0, huber_px=cfg.huber_px,
                      threads=cfg.flow_threads)
    report = None
    for n_round in range(cfg.global_ba_rounds):
        if log:
            log(f"final global BA: round {n_round + 1}/{cfg.global_ba_rounds}, {len(ids)} keyframes, "
                f"{len(edges)} edges")
        # round 1 may keep the window's last look at an edge; later rounds start from a
        # better estimate than any look the window took
        reuse_px = cfg.global_ba_reuse_px if n_round == 0 else 0.0
        G, disp, _, report = ba_round(G, disp, K_ba, ii, jj,
                                      lambda induced: operator.remeasure(images, edges, induced, reuse_px),
                                      fixed, params)
    G, disp = scaled_about_first(G, disp, length_before / max(path_length(G), 1e-12))
    for n, k in enumerate(ids):
        kf = graph.keyframes[k]
        kf.G = G[n].clone()
        kf.disp = disp[n].to(kf.disp.dtype, copy=True)
    return report
