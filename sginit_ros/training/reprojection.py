"""Differentiable view synthesis for training: back-project the target frame
with its depth, move the points into a source frame and sample that image."""
from __future__ import annotations

import torch
import torch.nn.functional as F


def pixel_rays(K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """B×3×(h·w) rays K⁻¹[u, v, 1] for pixel centres at integer coordinates."""
    v, u = torch.meshgrid(torch.arange(h, dtype=K.dtype, device=K.device),
                          torch.arange(w, dtype=K.dtype, device=K.device), indexing="ij")
    pix = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=K.dtype, device=K.device)])
    return torch.linalg.inv(K) @ pix


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """B×1×H×W depth -> B×3×H×W points in camera coordinates."""
    b, _, h, w = depth.shape
    return (pixel_rays(K, h, w) * depth.reshape(b, 1, -1)).reshape(b, 3, h, w)


def warp_source(source: torch.Tensor, depth_tgt: torch.Tensor, T_src_tgt: torch.Tensor,
                K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Source image resampled into the target view, and a mask of points in front of the source camera."""
    b, _, h, w = depth_tgt.shape
    pts = backproject(depth_tgt, K).reshape(b, 3, -1)
    cam = T_src_tgt[:, :3, :3] @ pts + T_src_tgt[:, :3, 3:]
    z = cam[:, 2:3]
    pix = (K @ cam)[:, :2] / z.clamp(min=1e-3)
    gx = 2 * pix[:, 0] / (w - 1) - 1
    gy = 2 * pix[:, 1] / (h - 1) - 1
    grid = torch.stack([gx, gy], -1).reshape(b, h, w, 2)
    warped = F.grid_sample(source, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return warped, (z > 1e-3).reshape(b, 1, h, w)
