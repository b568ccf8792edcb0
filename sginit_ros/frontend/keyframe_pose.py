"""A new keyframe's initial pose from the motion filter's flow (the essential matrix): its rotation
alone beside PoseNet's translation, or rotation and direction with the previous step's length."""
from __future__ import annotations

import numpy as np
import torch

from sginit_ros.geometry.two_view import relative_pose_from_flow


def two_view_rotation(last, check, K_full: np.ndarray, G_init: torch.Tensor) -> torch.Tensor:
    """The initializer's pose with its rotation relative to keyframe `last` replaced by the
    essential matrix's of the motion-filter flow (its translation is kept)."""
    guess = relative_pose_from_flow(*check, K_full)
    if guess is None:
        return G_init
    T_new_last = G_init @ torch.linalg.inv(last.G)
    T_new_last[:3, :3] = torch.from_numpy(guess[0][:3, :3])
    return T_new_last @ last.G


def two_view_guess(history: list, check, K_full: np.ndarray, G_init: torch.Tensor) -> torch.Tensor:
    """Rotation and translation direction from the essential matrix of the motion-filter
    flow; the step length continues the previous step (or a small one at the start)."""
    last = history[-1]
    guess = relative_pose_from_flow(*check, K_full)
    if guess is None:
        return G_init
    T_new_last = torch.from_numpy(guess[0])
    if len(history) >= 2:
        step = float(torch.linalg.norm((last.G @ torch.linalg.inv(history[-2].G))[:3, 3]))
    else:
        step = 0.1  # against inverse depth 1: a baseline a tenth of the scene depth
    T_new_last[:3, 3] *= step
    return T_new_last @ last.G
