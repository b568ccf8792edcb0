"""Initial values for new keyframes. `DefaultInit` is DROID-SLAM's default:
constant inverse depth during warm-up (the median of recent keyframes after
it) and the last keyframe's pose. `SGInit` takes them from the priors
(paper III-B): DepthNet's inverse depth and PoseNet's relative pose chained
from the previous keyframe, for the warm-up (Eq. 6, b = 0) and, unless
warmup_only, for every later keyframe."""
from __future__ import annotations

from typing import Protocol

import torch


class Initializer(Protocol):
    def keyframe(self, image, history: list, shape: tuple[int, int], initialized: bool
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """(G world->camera 4x4 float64, inverse depth (h, w)) for a new keyframe.
        history: the active keyframes, oldest first (each has .G and .disp)."""


class DefaultInit:
    name = "default"
    provides_pose = False  # the frontend may replace its pose with a two-view estimate

    def __init__(self, constant_velocity: bool = False):
        self.constant_velocity = constant_velocity

    def keyframe(self, image, history, shape, initialized):
        if not history:
            return torch.eye(4, dtype=torch.float64), torch.ones(shape, dtype=torch.float64)
        last = history[-1]
        G = last.G.clone()
        if self.constant_velocity and len(history) >= 2:
            # Constant velocity: repeat the last relative motion.
            prev = history[-2]
            G = last.G @ torch.linalg.inv(prev.G) @ last.G
        if initialized:
            recent = torch.stack([k.disp for k in history[-3:]])
            disp = torch.full(shape, float(recent.median()), dtype=torch.float64)
        else:
            disp = torch.ones(shape, dtype=torch.float64)
        return G, disp


class SGInit:
    """Priors-based initial values. The map takes the priors' scale from the warm-up on;
    with use_depth=False or use_pose=False one half comes from DefaultInit (the paper's
    depth-only / pose-only ablations)."""

    def __init__(self, priors, use_depth: bool = True, use_pose: bool = True, warmup_only: bool = False):
        self.priors = priors
        self.use_depth, self.use_pose, self.warmup_only = use_depth, use_pose, warmup_only
        self.fallback = DefaultInit()
        self.name = "sginit"

    @property
    def provides_pose(self) -> bool:
        return self.use_pose

    def flow_guess(self, last, image, K_ba: torch.Tensor):
        """BA-grid flow from keyframe `last` to a new frame that PoseNet's motion and the
        keyframe's depth induce (a start for the motion filter's DIS), or None."""
        if not self.use_pose or last.image is None:
            return None
        from sginit_ros.geometry.projective import induced_flow

        G_new = self._pose_after(last, image)
        flow = induced_flow(last.G[None], G_new[None], last.disp[None], K_ba)[0]
        return flow.numpy().astype("float32")

    def _pose_after(self, last, image) -> torch.Tensor:
        """G (world->camera) of `image` from PoseNet's motion after keyframe `last`."""
        T_last_new = self.priors.relative_pose(last.image, image)[0].cpu()
        return torch.linalg.inv(T_last_new) @ last.G  # world->new = (new<-last)(last<-world)

    def gives_prior_depth(self, initialized: bool) -> bool:
        """Whether keyframe() takes DepthNet's inverse depth at this stage of the map."""
        return self.use_depth and not (self.warmup_only and initialized)

    def prior_inv_depth(self, image, shape) -> torch.Tensor:
        return self.priors.inv_depth(image, size=shape)[0, 0].double().cpu()

    def keyframe(self, image, history, shape, initialized):
        G, disp = self.fallback.keyframe(image, history, shape, initialized)
        if self.warmup_only and initialized:
            return G, disp
        if self.gives_prior_depth(initialized):
            disp = self.prior_inv_depth(image, shape)
        if self.use_pose and history and history[-1].image is not None:
            G = self._pose_after(history[-1], image)
        return G, disp
