"""Initial values for new keyframes. `DefaultInit` is DROID-SLAM's default:
constant inverse depth during warm-up (the median of recent keyframes after
it) and the last keyframe's pose. The SG-Init initializer (priors) plugs in here."""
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
