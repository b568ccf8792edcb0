"""One round of the optimisation, shared by the window and the global BA: the flow the
estimate induces on every edge -> the update operator's targets and weights -> dense BA."""
from __future__ import annotations

from typing import Callable

import torch

from sginit_ros.backend.dba import BAParams, BAReport, dense_ba, induced_flow_of_edges


def ba_round(G: torch.Tensor, disp: torch.Tensor, K_ba: torch.Tensor, ii: torch.Tensor, jj: torch.Tensor,
             measure: Callable, fixed: torch.Tensor, params: BAParams, prior=None,
             scale_prior=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, BAReport]:
    """measure(induced (E, h, w, 2) float32) -> (targets, weights). Returns poses, depths, the
    weights (torch) and the BA report."""
    induced = induced_flow_of_edges(G, disp, K_ba, ii, jj)
    targets, weights = measure(induced)
    tw = torch.from_numpy(weights).double()
    # (targets as they are: dense_ba takes its own float64 copy, and a global BA's are tens of MB)
    G, disp, report = dense_ba(G, disp, K_ba, ii, jj, torch.from_numpy(targets), tw, fixed, params,
                               prior, scale_prior)
    return G, disp, tw, report
