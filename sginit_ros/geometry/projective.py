"""Pinhole projection with inverse depth and the flow a relative pose induces
(paper Eq. 2), with analytic Jacobians. Poses G are world->camera (T_cam_world);
a pixel p of frame i with inverse depth d maps to frame j as
    P = R_ji [x, y, 1] + t_ji d,  p' = (fx P_x / P_z + cx, fy P_y / P_z + cy),
with (x, y) the normalised coordinates of p: the point scaled by d, so the
transform stays linear in d."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from sginit_ros.geometry.lie import se3_adjoint, se3_inv, skew

MIN_DEPTH = 0.05  # points closer than this (in map units) are invalid


def pixel_grid(h: int, w: int, dtype=torch.float64, device=None) -> torch.Tensor:
    """(h, w, 2) pixel coordinates (u, v) of the pixel centres."""
    v, u = torch.meshgrid(torch.arange(h, dtype=dtype, device=device),
                          torch.arange(w, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v], -1)


@dataclass
class Projection:
    coords: torch.Tensor  # (E, h, w, 2) pixel coordinates in frame j
    valid: torch.Tensor  # (E, h, w) in front of the camera
    J_i: torch.Tensor | None = None  # (E, h, w, 2, 6) wrt a left perturbation of G_i
    J_j: torch.Tensor | None = None  # (E, h, w, 2, 6) wrt a left perturbation of G_j
    J_d: torch.Tensor | None = None  # (E, h, w, 2) wrt the inverse depth of the pixel in frame i


def project_edges(G_i: torch.Tensor, G_j: torch.Tensor, disp_i: torch.Tensor, intrinsics: torch.Tensor,
                  grid: torch.Tensor | None = None, jacobians: bool = False) -> Projection:
    """Project every pixel of frame i (inverse depth disp_i, (E, h, w)) into frame j.

    intrinsics: (4,) or (E, 4) fx, fy, cx, cy at the resolution of disp_i.
    """
    E, h, w = disp_i.shape
    if grid is None:
        grid = pixel_grid(h, w, disp_i.dtype, disp_i.device)
    k = intrinsics.reshape(-1, 4).to(disp_i.dtype)
    fx, fy, cx, cy = (k[:, n].reshape(-1, 1, 1) for n in range(4))
    x = (grid[..., 0] - cx) / fx
    y = (grid[..., 1] - cy) / fy
    G_ji = G_j @ se3_inv(G_i)
    R = G_ji[:, :3, :3].reshape(E, 1, 1, 3, 3)
    t = G_ji[:, :3, 3].reshape(E, 1, 1, 3)
    ray = torch.stack([x.expand(E, h, w), y.expand(E, h, w), torch.ones_like(disp_i)], -1)
    P = (R @ ray[..., None])[..., 0] + t * disp_i[..., None]
    Z = P[..., 2]
    valid = (Z > MIN_DEPTH * disp_i.clamp(min=0)) & (Z > 1e-9) & (disp_i > 0)
    Zs = torch.where(valid, Z, torch.ones_like(Z))
    u = fx * P[..., 0] / Zs + cx
    v = fy * P[..., 1] / Zs + cy
    out = Projection(torch.stack([u, v], -1), valid)
    if not jacobians:
        return out
    zero = torch.zeros_like(Zs)
    inv_z = 1.0 / Zs
    J_proj = torch.stack([
        torch.stack([fx.expand_as(Zs) * inv_z, zero, -fx * P[..., 0] * inv_z ** 2], -1),
        torch.stack([zero, fy.expand_as(Zs) * inv_z, -fy * P[..., 1] * inv_z ** 2], -1),
    ], -2)  # (E, h, w, 2, 3)
    eye = torch.eye(3, dtype=P.dtype, device=P.device)
    dP_dxi = torch.cat([disp_i[..., None, None] * eye, -skew(P)], -1)  # (E, h, w, 3, 6)
    out.J_j = J_proj @ dP_dxi
    # A left perturbation of G_i acts on the point in frame j through -Ad(G_ji).
    out.J_i = -(out.J_j @ se3_adjoint(G_ji).reshape(E, 1, 1, 6, 6))
    out.J_d = (J_proj @ t[..., None])[..., 0]
    return out


def induced_flow(G_i, G_j, disp_i, intrinsics) -> torch.Tensor:
    """(E, h, w, 2) flow from frame i to frame j under the given poses and inverse depth."""
    proj = project_edges(G_i, G_j, disp_i, intrinsics)
    h, w = disp_i.shape[-2:]
    return proj.coords - pixel_grid(h, w, disp_i.dtype, disp_i.device)
