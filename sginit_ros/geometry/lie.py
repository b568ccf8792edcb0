"""SE(3) in torch (float64 for poses). Tangent vectors are (tau, phi):
translation part first, rotation part second; perturbations act on the left,
T <- exp(xi) T."""
from __future__ import annotations

import torch

_EPS = 1e-9


def skew(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) -> (..., 3, 3) with skew(a) @ b = a x b."""
    z = torch.zeros_like(w[..., 0])
    return torch.stack([
        torch.stack([z, -w[..., 2], w[..., 1]], -1),
        torch.stack([w[..., 2], z, -w[..., 0]], -1),
        torch.stack([-w[..., 1], w[..., 0], z], -1),
    ], -2)


def _coefficients(theta: torch.Tensor):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3 with Taylor forms near 0."""
    small = theta < 1e-4
    t = torch.where(small, torch.ones_like(theta), theta)
    t2 = theta * theta
    a = torch.where(small, 1 - t2 / 6, torch.sin(t) / t)
    b = torch.where(small, 0.5 - t2 / 24, (1 - torch.cos(t)) / (t * t))
    c = torch.where(small, 1.0 / 6 - t2 / 120, (t - torch.sin(t)) / (t * t * t))
    return a, b, c


def so3_exp(phi: torch.Tensor) -> torch.Tensor:
    theta = phi.norm(dim=-1)
    a, b, _ = _coefficients(theta)
    W = skew(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device).expand(W.shape)
    return eye + a[..., None, None] * W + b[..., None, None] * (W @ W)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix -> rotation vector, via a quaternion (stable up to pi)."""
    r00, r11, r22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    w = 0.5 * torch.sqrt(torch.clamp(1 + r00 + r11 + r22, min=0))
    x = 0.5 * torch.sqrt(torch.clamp(1 + r00 - r11 - r22, min=0))
    y = 0.5 * torch.sqrt(torch.clamp(1 - r00 + r11 - r22, min=0))
    z = 0.5 * torch.sqrt(torch.clamp(1 - r00 - r11 + r22, min=0))
    x = torch.copysign(x, R[..., 2, 1] - R[..., 1, 2])
    y = torch.copysign(y, R[..., 0, 2] - R[..., 2, 0])
    z = torch.copysign(z, R[..., 1, 0] - R[..., 0, 1])
    # Away from pi the antisymmetric part is exact; the square roots lose digits near 0.
    anti = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    use_anti = (w > 0.5)[..., None]
    v = torch.where(use_anti, anti / (4 * torch.clamp(w, min=0.5))[..., None], torch.stack([x, y, z], -1))
    n = v.norm(dim=-1)
    angle = 2 * torch.atan2(n, w)
    small = n < 1e-8
    scale = torch.where(small, 2 / torch.clamp(w, min=_EPS), angle / torch.where(small, torch.ones_like(n), n))
    return scale[..., None] * v


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 4, 4)."""
    tau, phi = xi[..., :3], xi[..., 3:]
    theta = phi.norm(dim=-1)
    a, b, c = _coefficients(theta)
    W = skew(phi)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(W.shape)
    R = eye + a[..., None, None] * W + b[..., None, None] * (W @ W)
    V = eye + b[..., None, None] * W + c[..., None, None] * (W @ W)
    T = torch.zeros(*xi.shape[:-1], 4, 4, dtype=xi.dtype, device=xi.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = (V @ tau[..., None])[..., 0]
    T[..., 3, 3] = 1
    return T


def se3_log(T: torch.Tensor) -> torch.Tensor:
    R, t = T[..., :3, :3], T[..., :3, 3]
    phi = so3_log(R)
    theta = phi.norm(dim=-1)
    W = skew(phi)
    small = theta < 1e-4
    th = torch.where(small, torch.ones_like(theta), theta)
    # V^-1 = I - W/2 + (1/t^2)(1 - (t sin t) / (2 (1 - cos t))) W^2
    coef = torch.where(small, 1.0 / 12 + theta ** 2 / 720,
                       (1 - th * torch.sin(th) / (2 * (1 - torch.cos(th)))) / (th * th))
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand(W.shape)
    Vinv = eye - 0.5 * W + coef[..., None, None] * (W @ W)
    return torch.cat([(Vinv @ t[..., None])[..., 0], phi], -1)


def se3_inv(T: torch.Tensor) -> torch.Tensor:
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = torch.zeros_like(T)
    Rt = R.transpose(-1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ t[..., None])[..., 0]
    out[..., 3, 3] = 1
    return out


def se3_orthonormalize(T: torch.Tensor) -> torch.Tensor:
    """T with its rotation projected back onto SO(3) (the nearest rotation, by SVD): a
    pose that is re-composed again and again, G @ G_old^-1 @ G_new with the inverse taken
    as a transpose, otherwise grows its rounding error threefold per composition."""
    U, _, Vh = torch.linalg.svd(T[..., :3, :3])
    D = torch.ones(*T.shape[:-2], 3, dtype=T.dtype, device=T.device)
    D[..., 2] = torch.sign(torch.linalg.det(U @ Vh))
    out = T.clone()
    out[..., :3, :3] = (U * D[..., None, :]) @ Vh
    return out


def se3_adjoint(T: torch.Tensor) -> torch.Tensor:
    """6x6 adjoint for (tau, phi) ordering: exp(Ad(T) xi) = T exp(xi) T^-1."""
    R, t = T[..., :3, :3], T[..., :3, 3]
    A = torch.zeros(*T.shape[:-2], 6, 6, dtype=T.dtype, device=T.device)
    A[..., :3, :3] = R
    A[..., :3, 3:] = skew(t) @ R
    A[..., 3:, 3:] = R
    return A


def se3_interpolate(T0: torch.Tensor, T1: torch.Tensor, alpha: float) -> torch.Tensor:
    """Geodesic interpolation T0 * exp(alpha * log(T0^-1 T1))."""
    return T0 @ se3_exp(alpha * se3_log(se3_inv(T0) @ T1))
