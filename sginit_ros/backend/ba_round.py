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
    targets, weights = measure(induced_flow_of_edges(G, disp, K_ba, ii, jj))
    # (float32 as measured: dense_ba reads them so, and a global BA's float64 copies were tens of MB
    # beside its own arrays at its peak; the weights' float64 form is made once it is done)
    G, disp, report = dense_ba(G, disp, K_ba, ii, jj, torch.from_numpy(targets), torch.from_numpy(weights), fixed,
                               params, prior, scale_prior)
    return G, disp, torch.from_numpy(weights).double(), report
