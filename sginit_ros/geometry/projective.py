"""Pinhole projection with inverse depth and the flow a relative pose induces
(paper Eq. 2), with analytic Jacobians. Poses G are world->camera (T_cam_world);
a pixel p of frame i with inverse depth d maps to frame j as
    P = R_ji [x, y, 1] + t_ji d,  p' = (fx P_x / P_z + cx, fy P_y / P_z + cy),
with (x, y) the normalised coordinates of p: the point scaled by d, so the
transform stays linear in d."""
from __future__ import annotations

from dataclasses import dataclass

import torch

from sginit_ros.geometry.lie import se3_adjoint, se3_inv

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
                  grid: torch.Tensor | None = None, jacobians: bool = False, jacobian_i: bool = True) -> Projection:
    """Project every pixel of frame i (inverse depth disp_i, (E, h, w)) into frame j.

    intrinsics: (4,) or (E, 4) fx, fy, cx, cy at the resolution of disp_i.
    jacobian_i=False leaves J_i out: it is -J_j Ad(G_j G_i^-1), which a caller can
    apply to J_j's accumulated blocks instead of to every pixel.
    """
    E, h, w = disp_i.shape
    if grid is None:
        grid = pixel_grid(h, w, disp_i.dtype, disp_i.device)
    k = intrinsics.reshape(-1, 4).to(disp_i.dtype)
    fx, fy, cx, cy = (k[:, n].reshape(-1, 1, 1) for n in range(4))
    x = (grid[..., 0] - cx) / fx
    y = (grid[..., 1] - cy) / fy
    G_ji = G_j @ se3_inv(G_i)
    # Written out per component: batched 3x3 / 2x3 matmuls over every pixel are many
    # times slower on a CPU than these elementwise products (the BA's main cost).
    R = G_ji[:, :3, :3].reshape(E, 1, 1, 3, 3)
    t = G_ji[:, :3, 3].reshape(E, 1, 1, 3)
    d = disp_i
    X = R[..., 0, 0] * x + R[..., 0, 1] * y + R[..., 0, 2] + t[..., 0] * d
    Y = R[..., 1, 0] * x + R[..., 1, 1] * y + R[..., 1, 2] + t[..., 1] * d
    Z = R[..., 2, 0] * x + R[..., 2, 1] * y + R[..., 2, 2] + t[..., 2] * d
    valid = (Z > MIN_DEPTH * d.clamp(min=0)) & (Z > 1e-9) & (d > 0)
    Zs = torch.where(valid, Z, torch.ones_like(Z))
    inv_z = 1.0 / Zs
    u = fx * X * inv_z + cx
    v = fy * Y * inv_z + cy
    out = Projection(torch.stack([u, v], -1), valid)
    if not jacobians:
        return out
    a = fx * inv_z  # du/dX
    b = fy * inv_z  # dv/dY
    au = -a * X * inv_z  # du/dZ
    bv = -b * Y * inv_z  # dv/dZ
    # d(u, v)/d(v_j, w_j): the projection Jacobian times dP/dxi = [d I | -skew(P)], written
    # entry by entry into one tensor (stacking rows copied every entry twice more)
    J = torch.empty(*Zs.shape, 2, 6, dtype=Zs.dtype, device=Zs.device)
    for col, (ju, jv) in enumerate(((a * d, 0.0), (0.0, b * d), (au * d, bv * d), (au * Y, bv * Y - b * Z),
                                    (a * Z - au * X, -bv * X), (-a * Y, b * X))):
        J[..., 0, col] = ju
        J[..., 1, col] = jv
    out.J_j = J  # (E, h, w, 2, 6)
    # A left perturbation of G_i acts on the point in frame j through -Ad(G_ji).
    if jacobian_i:
        out.J_i = -(out.J_j.reshape(E, -1, 6) @ se3_adjoint(G_ji)).reshape(E, h, w, 2, 6)
    out.J_d = torch.stack([a * t[..., 0] + au * t[..., 2], b * t[..., 1] + bv * t[..., 2]], -1)
    return out


def induced_flow(G_i, G_j, disp_i, intrinsics) -> torch.Tensor:
    """(E, h, w, 2) flow from frame i to frame j under the given poses and inverse depth."""
    proj = project_edges(G_i, G_j, disp_i, intrinsics)
    h, w = disp_i.shape[-2:]
    return proj.coords - pixel_grid(h, w, disp_i.dtype, disp_i.device)


def frame_distance(G_i, G_j, disp_i, disp_j, intrinsics, beta: float = 0.3) -> float:
    """DROID's keyframe distance: the mean length of the flow between frames i and j, mixing
    the full motion's (weight beta) with the translation alone's (1 - beta, so a pure
    rotation counts as little baseline), averaged over both directions. G: (4, 4)
    world->camera; disp: (h, w); BA-grid pixels."""
    def one_way(Ga, Gb, disp):
        T_ba = Gb @ se3_inv(Ga)
        T_trans = torch.eye(4, dtype=T_ba.dtype)
        T_trans[:3, 3] = T_ba[:3, 3]
        eye = torch.eye(4, dtype=T_ba.dtype)
        lengths = []
        for T in (T_ba, T_trans):
            proj = project_edges(eye[None], T[None], disp[None], intrinsics)
            h, w = disp.shape
            flow = (proj.coords - pixel_grid(h, w, disp.dtype)).norm(dim=-1)[proj.valid]
            lengths.append(float(flow.mean()) if flow.numel() else float("inf"))
        return beta * lengths[0] + (1 - beta) * lengths[1]

    return 0.5 * (one_way(G_i, G_j, disp_i) + one_way(G_j, G_i, disp_j))
