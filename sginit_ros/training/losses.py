"""Self-supervised losses (paper Eq. 4, Monodepth2's minimum reprojection and
auto-masking, edge-aware smoothness) and the SC-Depth V3-style zero-shot
guidance terms, which use pseudo-depth only through scale-invariant forms."""
from __future__ import annotations

import torch
import torch.nn.functional as F

from sginit_ros.geometry.lie import so3_exp
from sginit_ros.training.reprojection import backproject

SSIM_WEIGHT = 0.85


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3×3 windows with reflection padding."""
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
    sxx = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
    syy = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
    sxy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sxy + c2)
    den = (mu_x ** 2 + mu_y ** 2 + c1) * (sxx + syy + c2)
    return num / den


def photometric_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """B×1×H×W: 0.85·(1−SSIM)/2 + 0.15·L1, averaged over colour channels (Eq. 4)."""
    l1 = (pred - target).abs().mean(1, keepdim=True)
    d_ssim = ((1 - ssim(pred, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return SSIM_WEIGHT * d_ssim + (1 - SSIM_WEIGHT) * l1


def min_reprojection_loss(target: torch.Tensor, warped: list[torch.Tensor], sources: list[torch.Tensor],
                          automask: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum over sources; with auto-masking the unwarped sources
    compete too, so pixels that move with the camera (or not at all) drop out.
    Returns (mean loss, fraction of pixels auto-masked)."""
    errors = [photometric_error(w, target) for w in warped]
    if automask:
        ident = [photometric_error(s, target) + 1e-5 * torch.randn_like(errors[0]) for s in sources]
        stack = torch.cat(ident + errors, 1)
        value, idx = stack.min(1)
        masked = (idx < len(ident)).float().mean()
        return value.mean(), masked
    return torch.cat(errors, 1).min(1)[0].mean(), torch.zeros(())


def edge_aware_smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Gradients of mean-normalised disparity, down-weighted across image edges."""
    d = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def surface_normals(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """B×3×(H−1)×(W−1) unit normals from forward differences of back-projected points."""
    pts = backproject(depth, K)
    du = pts[..., :-1, 1:] - pts[..., :-1, :-1]
    dv = pts[..., 1:, :-1] - pts[..., :-1, :-1]
    return F.normalize(torch.cross(du, dv, dim=1), dim=1, eps=1e-6)


def normal_loss(depth: torch.Tensor, pseudo_depth: torch.Tensor, valid: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Mean absolute difference of the normals of predicted and pseudo depth (scale-invariant)."""
    n_pred = surface_normals(depth, K)
    n_ref = surface_normals(pseudo_depth, K)
    m = (valid[..., :-1, :-1] & valid[..., 1:, 1:] & valid[..., :-1, 1:] & valid[..., 1:, :-1]).float()
    return ((n_pred - n_ref).abs().mean(1, keepdim=True) * m).sum() / m.sum().clamp(min=1)


def _pair_loss(z_a, z_b, p_a, p_b, ratio: float):
    """Ordinal loss on log-depth pairs: ranked pairs by log(1+exp(−l·Δ)), equal pairs by Δ²."""
    r = p_a / p_b
    label = (r > 1 + ratio).float() - (r < 1 / (1 + ratio)).float()
    diff = z_a - z_b
    ranked = F.softplus(-label * diff)
    equal = diff ** 2
    return torch.where(label != 0, ranked, equal).mean()


def _masked_mean_var(x: torch.Tensor, ok: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-row (B×1) mean and variance of B×N values over the pixels where ok."""
    m = ok.to(x.dtype)
    n = m.sum(1, keepdim=True).clamp(min=1)
    mu = (x * m).sum(1, keepdim=True) / n
    return mu, ((x - mu) ** 2 * m).sum(1, keepdim=True) / n


def _standardised(z: torch.Tensor, ok: torch.Tensor) -> torch.Tensor:
    """Log-depth per image to zero mean and unit spread over valid pixels. The pair loss
    keeps falling as ranked pairs move apart, so on raw log-depth it pays to exaggerate
    contrasts (measured: the ground at the near bound and the facades at the far bound
    scored better than the true depth); standardised, a map cannot gain by stretching."""
    mu, var = _masked_mean_var(z, ok)
    return (z - mu) / (var.sqrt() + 1e-6)


def scale_invariant_log_loss(depth: torch.Tensor, pseudo_depth: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Eigen et al.'s scale-invariant log error (lambda = 1): the variance over valid pixels
    of log(depth) - log(pseudo). Beyond SC-Depth V3: ranking and normals alone let the
    facades drift to the far depth bound on a short CPU schedule."""
    b = depth.shape[0]
    r = (torch.log(depth.clamp(min=1e-3)) - torch.log(pseudo_depth.clamp(min=1e-3))).reshape(b, -1)
    return _masked_mean_var(r, valid.reshape(b, -1))[1].mean()


def ranking_loss(depth: torch.Tensor, pseudo_depth: torch.Tensor, valid: torch.Tensor, pairs: int = 3000,
                 ratio: float = 0.15, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random global pairs plus edge-guided pairs straddling pseudo-depth edges."""
    b, _, h, w = depth.shape
    ok = valid.reshape(b, -1)
    z = _standardised(torch.log(depth.clamp(min=1e-3)).reshape(b, -1), ok)
    p = pseudo_depth.reshape(b, -1)
    losses = []
    for k in range(b):
        idx = torch.nonzero(ok[k]).squeeze(1)
        if idx.numel() < 16:
            continue
        a = idx[torch.randint(idx.numel(), (pairs,), generator=generator, device=idx.device)]
        c = idx[torch.randint(idx.numel(), (pairs,), generator=generator, device=idx.device)]
        losses.append(_pair_loss(z[k, a], z[k, c], p[k, a], p[k, c], ratio))
        # edge-guided: pixels of strong log-pseudo-depth gradient, paired across the edge
        lp = torch.log(pseudo_depth[k, 0].clamp(min=1e-3))
        gx = F.pad(lp[:, 2:] - lp[:, :-2], (1, 1))
        gy = F.pad(lp[2:, :] - lp[:-2, :], (0, 0, 1, 1))
        mag = (gx ** 2 + gy ** 2).sqrt().reshape(-1) * ok[k]
        strong = torch.nonzero(mag > mag.max() * 0.1).squeeze(1) if mag.max() > 0 else idx[:0]
        if strong.numel() >= 16:
            e = strong[torch.randint(strong.numel(), (pairs,), generator=generator, device=idx.device)]
            dirx, diry = gx.reshape(-1)[e] / (mag[e] + 1e-6), gy.reshape(-1)[e] / (mag[e] + 1e-6)
            step = torch.randint(2, 8, (pairs,), generator=generator, device=idx.device).float()
            u, v = (e % w).float(), (e // w).float()
            ua = (u - step * dirx).round().clamp(0, w - 1).long()
            va = (v - step * diry).round().clamp(0, h - 1).long()
            ub = (u + step * dirx).round().clamp(0, w - 1).long()
            vb = (v + step * diry).round().clamp(0, h - 1).long()
            ia, ib = va * w + ua, vb * w + ub
            both = ok[k, ia] & ok[k, ib]
            if both.any():
                losses.append(_pair_loss(z[k, ia[both]], z[k, ib[both]], p[k, ia[both]], p[k, ib[both]], ratio))
    return torch.stack(losses).mean() if losses else depth.sum() * 0


def rotation_loss(R_pred: torch.Tensor, rotvec_ref: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean angle (rad) between predicted rotations (..., 3, 3) and reference rotation
    vectors (..., 3) where valid; 0 when none is."""
    R_ref = so3_exp(rotvec_ref.to(R_pred.dtype))
    M = R_pred @ R_ref.transpose(-1, -2)
    # the angle from the trace, kept away from arccos' infinite slope at 0 and pi
    cos = ((M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1 + 1e-6, 1 - 1e-6)
    angle = torch.arccos(cos)
    w = valid.to(angle.dtype)
    return (angle * w).sum() / w.sum().clamp(min=1)
