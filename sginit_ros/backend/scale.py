"""The map's scale against DepthNet's: the warm-up's photometric step-length search, the
ratio the map settles at after the warm-up (the depth-scale prior's target), and the scale
anchor, which after each window BA rescales the window by a power of its drift from the
warm-up's ratio where the search gave the warm-up DepthNet's scale, else from the ratio of the
first window without warm-up keyframes.

Monocular flows barely see the window's scale, so it drifts; DepthNet's scale against the
truth is noisy frame to frame but does not drift, so a small gain cancels the drift and
averages DepthNet's noise over the keyframes the gain spans."""
from __future__ import annotations

import numpy as np
import torch

from sginit_ros.backend.dba import ScalePrior, log_depth_information
from sginit_ros.frontend.types import Keyframe
from sginit_ros.geometry.flow import photometric_check, upsample_flow
from sginit_ros.geometry.lie import se3_inv
from sginit_ros.geometry.projective import induced_flow

# Step-length factors the warm-up tries against the depth prior (geometric, 0.25x to 4x).
STEP_SEARCH_FACTORS = np.geomspace(0.25, 4.0, 33)
PHOTO_ERROR_CAP = 20.0  # grey levels: beyond, a pixel is occluded or off, not more wrong


def path_length(G: torch.Tensor) -> float:
    """Length of the path through the camera centres of world->camera poses (N, 4, 4)."""
    centres = -(G[:, :3, :3].transpose(1, 2) @ G[:, :3, 3:])[..., 0]
    return float(torch.linalg.norm(centres[1:] - centres[:-1], dim=1).sum())


def scaled_about_first(G: torch.Tensor, disp: torch.Tensor, s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The same map s times larger about the first camera's centre c0: every camera keeps its
    rotation, t_k -> s t_k + (s - 1) R_k c0, inverse depth -> disp / s (the flows are unchanged)."""
    c0 = -(G[0, :3, :3].T @ G[0, :3, 3])
    scaled = G.clone()
    scaled[:, :3, 3] = s * G[:, :3, 3] + (s - 1) * (G[:, :3, :3] @ c0)
    scaled[0] = G[0]  # (unchanged in exact arithmetic: the gauge, to the last bit)
    return scaled, disp / s


def rescaled_steps(kfs: list[Keyframe], factor: float) -> list[torch.Tensor]:
    """The keyframes' poses (world->camera) with every step's translation times factor, the first
    pose kept (the chain scaled about the first camera)."""
    out = [kfs[0].G]
    for a, b in zip(kfs[:-1], kfs[1:]):
        T = b.G @ se3_inv(a.G)  # T_b_a as it was
        T[:3, 3] *= factor
        out.append(T @ out[-1])
    return out


def observed_prior_scale(depthnet, G, disp, tw, ii, jj, K_ba) -> float | None:
    """Map inverse depth per unit of DepthNet's (depthnet: (N, h, w), NaN where none) where the
    flows determine depth: the median over keyframes of each one's information-weighted mean
    log-ratio, or None where no keyframe has information."""
    term = ScalePrior.build(depthnet, log_depth_information(G, disp, K_ba, ii, jj, tw), 1.0)
    if term is None:
        return None
    logs = term.mean_log_ratio(disp)[term.u.sum(1) > 0]
    return float(torch.exp(logs.median())) if len(logs) else None


class ScaleKeeper:
    def __init__(self, anchor_gain: float, holds_warmup: bool = False):
        self.anchor_gain = anchor_gain
        # the warm-up's steps are searched to DepthNet's scale (frontend.warmup_depth_scale): its
        # ratio is the one to hold (without the search it is PoseNet's and DepthNet's compromise,
        # which the next keyframes leave: docs/RESULTS.md)
        self.holds_warmup = holds_warmup
        self.warmup_last_id = -1  # the newest keyframe of the last warm-up
        self.new_session()

    def new_session(self) -> None:
        self.warmup_prior_scale: float | None = None  # map per DepthNet inverse depth after the warm-up
        self._step_factors: dict[tuple[int, int], float | None] = {}  # (a.id, b.id): a warm-up step's best factor
        self.anchor_scale: float | None = None  # the ratio the scale anchor holds

    def sets_anchor(self, window_ids: list[int], warmup: bool) -> bool:
        """Whether a run on this window sets the anchor's ratio: the warm-up where holds_warmup,
        else (or where the warm-up gave no ratio) the first window free of warm-up keyframes."""
        if self.anchor_gain <= 0 or self.anchor_scale is not None:
            return False
        return self.holds_warmup if warmup else window_ids[0] > self.warmup_last_id

    def anchor(self, G, disp, observed: float | None, target: float | None):
        """Undo the anchor's share of the window's drift from `target` (a similarity about its
        oldest camera, which leaves every flow as it is)."""
        if target is None or observed is None:
            return G, disp
        return scaled_about_first(G, disp, (observed / target) ** self.anchor_gain)

    def warmup_poses_to_depth_scale(self, kfs: list[Keyframe], K_ba: torch.Tensor, s: int) -> float | None:
        """Give the warm-up's translations the depth prior's scale. PoseNet reads speed poorly and
        the two-view guess only continues a step length, so the warm-up's depths and poses start in
        two scales, which the BA settles by shrinking the map; flow cannot tell (DIS started from a
        short step's induced flow stays near it). So each warm-up step's length is searched along
        its direction for the smallest photometric error of the previous keyframe warped with its
        DepthNet depth; the median of the best factors rescales every step. Returns the factor, or
        None when the priors gave no depth."""
        factor = self.warmup_factor(kfs, K_ba, s)
        if factor is not None:
            for kf, G in zip(kfs, rescaled_steps(kfs, factor)):
                kf.G = G
        return factor

    def warmup_factor(self, kfs: list[Keyframe], K_ba: torch.Tensor, s: int) -> float | None:
        """The median of the best factors of the steps between kfs (a warm-up being collected), or
        None. Each step is searched once and remembered: until the warm-up's BA its keyframes keep
        their first poses and depths, so the mapper can search ahead while frames arrive."""
        if len(kfs) < 2 or any(kf.prior_disp is None for kf in kfs[:-1]):
            return None
        for a, b in zip(kfs[:-1], kfs[1:]):
            if (a.id, b.id) not in self._step_factors:
                self._step_factors[a.id, b.id] = self._best_step_factor(a, b, b.G @ se3_inv(a.G), K_ba, s)
        best = [f for f in (self._step_factors[a.id, b.id] for a, b in zip(kfs[:-1], kfs[1:])) if f is not None]
        return float(np.median(best)) if best else None

    @staticmethod
    def _best_step_factor(a: Keyframe, b: Keyframe, T: torch.Tensor, K_ba, s: int) -> float | None:
        """The factor on the translation of T (T_b_a, b's pose from a; 0.25x-4x) whose induced
        flow, with a's depth, best explains image b, or None without motion. The error is the mean
        grey-level difference truncated at PHOTO_ERROR_CAP (a median of whole grey levels is flat
        over a range of factors, and on low texture over all of them); ties go to the factor
        nearest 1 (no evidence: no change)."""
        if float(torch.linalg.norm(T[:3, 3])) < 1e-9:
            return None
        errors = []
        for f in STEP_SEARCH_FACTORS:
            Tf = T.clone()
            Tf[:3, 3] *= f
            flow = induced_flow(a.G[None], (Tf @ a.G)[None], a.disp[None], K_ba)[0].numpy()
            _, photo, inside = photometric_check(a.image, b.image, upsample_flow(flow, s, a.image.shape[:2]))
            errors.append(float(np.minimum(photo[inside], PHOTO_ERROR_CAP).mean()) if inside.mean() > 0.2 else np.inf)
        errors = np.asarray(errors)
        if not np.isfinite(errors).any():
            return None
        nearest_one = np.abs(np.log(STEP_SEARCH_FACTORS))
        best = np.flatnonzero(errors <= errors.min() + 1e-6)
        return float(STEP_SEARCH_FACTORS[best[np.argmin(nearest_one[best])]])
