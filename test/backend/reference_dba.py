"""The dense BA as straightforward torch code (vectorised per pixel, no compiled kernels): the
reference the compiled one (sginit_ros/backend/dba.py) is checked against. Its step is the same
Gauss-Newton / Levenberg-Marquardt with a Schur complement over the depths, assembled from
project_edges' per-pixel Jacobians with index_add."""
from __future__ import annotations

import torch

from sginit_ros.backend.dba import BACKTRACK, MAX_DISP, MIN_DISP, BAParams, BAReport, ScalePrior
from sginit_ros.geometry.lie import se3_adjoint, se3_exp, se3_inv
from sginit_ros.geometry.projective import pixel_grid, project_edges

SCHUR_CHUNK = 64  # depth maps per step of the Schur complement's assembly (bounded memory)


def robust_factor(r: torch.Tensor, huber_px: float) -> torch.Tensor | None:
    """(..., 1) Huber weight of each pixel's 2-vector residual (IRLS), or None for least squares:
    the confidence of flow targets misses consistent-but-wrong matches at large motion."""
    if huber_px <= 0:
        return None
    norm = torch.linalg.norm(r, dim=-1, keepdim=True)
    return torch.where(norm > huber_px, huber_px / norm.clamp(min=1e-12), torch.ones_like(norm))


def log_depth_information(poses, disps, intrinsics, ii, jj, weights, grid=None) -> torch.Tensor:
    """(N, h w) how strongly the flows pin each pixel's log inverse depth: sum over the edges
    leaving its map of weight * |d coords / d log d|^2. (Confidence alone is high where flow is
    sure but parallax is small, e.g. far away, and says nothing of depth there.)"""
    N = disps.shape[0]
    proj = project_edges(poses[ii], poses[jj], disps[ii], intrinsics, grid, jacobians=True, jacobian_i=False)
    w = weights * proj.valid[..., None]
    per_edge = (w * proj.J_d ** 2).sum(-1) * disps[ii] ** 2
    return torch.zeros(N, disps[0].numel(), dtype=disps.dtype).index_add_(0, ii, per_edge.reshape(len(ii), -1))


def _cost(poses, disps, intrinsics, ii, jj, targets, weights, grid, prior, alpha, huber_px=0.0,
          scale: ScalePrior | None = None) -> float:
    proj = project_edges(poses[ii], poses[jj], disps[ii], intrinsics, grid)
    w = weights * proj.valid[..., None]
    r = targets - proj.coords
    f = robust_factor(r, huber_px)
    if f is not None:  # Huber: rho(x) = 2k|x| - k^2 past k, i.e. x^2 (2f - f^2) with f = k/|x|
        w = w * (2 * f - f * f)
    cost = (w * r * r).sum()
    if prior is not None and alpha > 0:
        ok = torch.isfinite(prior) & (prior > 0)
        cost = cost + alpha * ((disps - prior)[ok] ** 2).sum()
    if scale is not None:
        cost = cost + (scale.residual(disps) ** 2).sum()
    return float(cost)


def dense_ba(poses: torch.Tensor, disps: torch.Tensor, intrinsics: torch.Tensor, ii: torch.Tensor,
             jj: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor, fixed: torch.Tensor,
             params: BAParams = BAParams(), prior: torch.Tensor | None = None,
             scale_prior: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, BAReport]:
    """Refine poses (N,4,4) and disps (N,h,w); returns new tensors and a report.

    targets, weights: (E, h, w, 2); ii, jj: (E,) keyframe indices; fixed: (N,) bool.
    prior, scale_prior: (N, h, w) inverse depths (NaN where a map has none) for the
    prior_weight and scale_weight residuals.
    Never returns NaN: a degenerate or diverging step is rejected and reported.
    """
    poses = poses.clone()
    disps = disps.clone()
    N, h, w = disps.shape
    dt = poses.dtype
    grid = pixel_grid(h, w, dt, poses.device)
    targets = targets.to(dt)
    weights = torch.nan_to_num(weights.to(dt), nan=0.0, posinf=0.0).clamp(min=0)
    bad = ~torch.isfinite(targets)
    if bad.any():  # a broken target gets no say instead of poisoning the whole system
        weights = torch.where(bad, torch.zeros_like(weights), weights)
        targets = torch.nan_to_num(targets, nan=0.0, posinf=0.0, neginf=0.0)
    alpha = params.prior_weight if prior is not None else 0.0
    prior_ok = None
    if alpha > 0:
        prior = prior.to(dt)
        prior_ok = torch.isfinite(prior) & (prior > 0)
    scale_term = None
    if scale_prior is not None and params.scale_weight > 0 and not params.motion_only:
        scale_term = ScalePrior.build(scale_prior.to(dt), log_depth_information(poses, disps, intrinsics, ii, jj,
                                                                                weights, grid), params.scale_weight)
    var = torch.full((N,), -1, dtype=torch.long)
    free = (~fixed).nonzero().flatten()
    var[free] = torch.arange(len(free))
    M = len(free)
    report = BAReport(cost_before=_cost(poses, disps, intrinsics, ii, jj, targets, weights, grid, prior, alpha,
                                        params.huber_px, scale_term),
                      cost_after=float("nan"), iterations=0)
    if not torch.isfinite(torch.tensor(report.cost_before)):
        report.skipped = True
        report.cost_after = report.cost_before
        report.notes.append("non-finite cost at start; BA skipped")
        return poses, disps, report
    lm = params.lm
    cost = report.cost_before
    for _ in range(params.iterations):
        step = _gauss_newton_step(poses, disps, intrinsics, ii, jj, targets, weights, grid, var, M, params, lm,
                                  prior, prior_ok, alpha, scale_term)
        if step is None:
            report.notes.append("singular system; step skipped")
            report.rejected_steps += 1
            lm *= 10
            continue
        dxi, dd = step
        # Gauss-Newton overshoots far from the optimum: backtrack before giving up.
        for scale in BACKTRACK:
            new_poses = poses.clone()
            if M:
                new_poses[free] = se3_exp(scale * dxi.reshape(M, 6)) @ poses[free]
            new_disps = (disps + scale * dd.reshape(N, h, w)).clamp(MIN_DISP, MAX_DISP) if dd is not None else disps
            new_cost = _cost(new_poses, new_disps, intrinsics, ii, jj, targets, weights, grid, prior, alpha,
                             params.huber_px, scale_term)
            if new_cost == new_cost and new_cost <= cost:
                break
        report.iterations += 1
        if not (new_cost == new_cost) or new_cost > cost:  # NaN, or no descent at any step length
            report.rejected_steps += 1
            lm *= 10
            continue
        poses, disps, cost = new_poses, new_disps, new_cost
    report.cost_after = cost
    return poses, disps, report


def _gauss_newton_step(poses, disps, intrinsics, ii, jj, targets, weights, grid, var, M, params: BAParams, lm,
                       prior, prior_ok, alpha, scale: ScalePrior | None = None):
    N, h, w = disps.shape
    n = h * w
    E = len(ii)
    dt = poses.dtype
    proj = project_edges(poses[ii], poses[jj], disps[ii], intrinsics, grid, jacobians=True, jacobian_i=False)
    W = (weights * proj.valid[..., None]).reshape(E, n, 2)
    r = (targets - proj.coords).reshape(E, n, 2)
    r = torch.where(W > 0, r, torch.zeros_like(r))
    f = robust_factor(r, params.huber_px)
    if f is not None:
        W = W * f
    Jj = proj.J_j.reshape(E, n, 2, 6)
    Jd = proj.J_d.reshape(E, n, 2)

    # Per pixel J_i = -J_j Ad(G_ji), so frame i's blocks follow from frame j's per edge:
    # Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, gi = -Ad^T gj (half the per-pixel work).
    Ad = se3_adjoint(poses[jj] @ se3_inv(poses[ii]))  # (E, 6, 6)
    WJj = W[..., None] * Jj
    WJt = WJj.reshape(E, 2 * n, 6).transpose(1, 2)
    Hjj = WJt @ Jj.reshape(E, 2 * n, 6)
    gj = (WJt @ r.reshape(E, 2 * n, 1))[..., 0]
    AdT = Ad.transpose(1, 2)
    Hij = -(AdT @ Hjj)
    Hii = -(Hij @ Ad)
    gi = -(AdT @ gj[..., None])[..., 0]

    H_blocks, g = _assemble_pose_system(Hii, Hjj, Hij, gi, gj, var[ii], var[jj], M)

    if params.motion_only:
        dxi = _solve(_dense(H_blocks, M), g, lm, params.ep)
        return (dxi, None) if dxi is not None else None

    # Depth (block-diagonal) terms and pose-depth coupling.
    C = torch.zeros(N, n, dtype=dt).index_add_(0, ii, (W * Jd * Jd).sum(-1))
    bz = torch.zeros(N, n, dtype=dt).index_add_(0, ii, (W * Jd * r).sum(-1))
    C = C * (1 + lm) + params.depth_damping
    if alpha > 0:
        ok = prior_ok.reshape(N, n).to(dt)
        C += alpha * ok
        bz += alpha * ok * torch.nan_to_num(prior.reshape(N, n) - disps.reshape(N, n), nan=0.0)
    # The scale prior adds a a^T to depth block k (a: its residual's row): with c = 1/diag,
    # (diag + a a^T)^-1 = diag(c) - gamma v v^T, v = c a, gamma = 1 / (1 + a.v) (Sherman-Morrison).
    rank1 = None
    if scale is not None:
        a = scale.jacobian(disps)
        bz = bz - a * scale.residual(disps)[:, None]
        v = a / C
        rank1 = (v, 1.0 / (1.0 + (a * v).sum(1)))
    Ej = WJj[:, :, 0] * Jd[:, :, 0, None] + WJj[:, :, 1] * Jd[:, :, 1, None]  # (E, n, 6)
    del proj, Jj, WJj, WJt  # (E, n, 2, 6) each: freed before the coupling blocks are built
    Ei = -(Ej @ Ad)
    Cinv = 1.0 / C

    def solve_depth(b):  # (block of depth maps)^-1 b, per map
        x = Cinv * b
        if rank1 is not None:
            v, gamma = rank1
            x = x - v * (gamma * (v * b).sum(1))[:, None]
        return x

    if not M:
        return torch.zeros(0, dtype=dt), solve_depth(bz)
    # Pose-depth coupling per depth map k: only the poses of the edges leaving k touch it,
    # so it is kept as one (n, 6) block per (depth map, free pose) pair ("slot") instead
    # of a dense (N, n, 6M) array.
    slot_k, slot_var, B = _coupling_slots(Ei, Ej, ii, var[ii], var[jj], M)
    # Schur complement S = H - sum_k B_k^T C_k^-1 B_k: per depth map k, its slots side by side
    # as one (n, 6 S) matrix, so all of k's slot pairs come from one product (gathering two (n, 6)
    # blocks per pair instead cost more than the rest of the step)
    S = _subtract_depth_coupling(H_blocks, B, slot_k, slot_var, Cinv, M)
    if rank1 is not None:  # + gamma_k (B_p^T v_k)(B_q^T v_k)^T for every slot pair (p, q) on map k
        v, gamma = rank1
        u = torch.einsum("snd,sn->sd", B, v[slot_k])
        p, q = (slot_k[:, None] == slot_k[None, :]).nonzero(as_tuple=True)
        S.index_add_(0, slot_var[p] * M + slot_var[q], gamma[slot_k[p], None, None] * u[p, :, None] * u[q, None, :])
    rhs = g.reshape(M, 6).index_add(0, slot_var, -torch.einsum("snd,sn->sd", B, solve_depth(bz)[slot_k]))
    dxi = _solve(_dense(S, M), rhs.reshape(6 * M), lm, params.ep)
    if dxi is None:
        return None
    x = dxi.reshape(M, 6)
    ex = torch.zeros(N, n, dtype=dt).index_add_(0, slot_k, torch.einsum("snd,sd->sn", B, x[slot_var]))
    return dxi, solve_depth(bz - ex)


def _assemble_pose_system(Hii, Hjj, Hij, gi, gj, vi, vj, M):
    """Sum the per-edge 6x6 blocks into the pose system, as (M*M, 6, 6) blocks with block
    (a, b) at a*M + b, and the (6M,) gradient; vi, vj: each edge's free-pose index (-1 for
    a fixed pose)."""
    dt = Hii.dtype
    a_ok, b_ok = vi >= 0, vj >= 0
    both = a_ok & b_ok
    keys = torch.cat([vi[a_ok] * (M + 1), vj[b_ok] * (M + 1), vi[both] * M + vj[both], vj[both] * M + vi[both]])
    blocks = torch.cat([Hii[a_ok], Hjj[b_ok], Hij[both], Hij[both].transpose(1, 2)])
    H = torch.zeros(M * M, 6, 6, dtype=dt).index_add_(0, keys, blocks)
    g = torch.zeros(M, 6, dtype=dt).index_add_(0, torch.cat([vi[a_ok], vj[b_ok]]), torch.cat([gi[a_ok], gj[b_ok]]))
    return H, g.reshape(6 * M)


def _dense(blocks: torch.Tensor, M: int) -> torch.Tensor:
    """(M*M, 6, 6) blocks -> the (6M, 6M) matrix."""
    return blocks.reshape(M, M, 6, 6).permute(0, 2, 1, 3).reshape(6 * M, 6 * M)


def _coupling_slots(Ei, Ej, ii, vi, vj, M):
    """The pose-depth coupling blocks of every edge (Ei for its source pose, Ej for its
    target pose, both on the source's depth map), summed per (depth map, free pose):
    returns each slot's depth map, pose index and (n, 6) block."""
    # a fixed pose (index -1) gets key -1, a dummy slot dropped at the end: no masked copies of Ei, Ej
    key_i = torch.where(vi >= 0, ii * M + vi, -1)
    key_j = torch.where(vj >= 0, ii * M + vj, -1)
    keys, inverse = torch.unique(torch.cat([key_i, key_j]), return_inverse=True)
    B = torch.zeros(len(keys), *Ei.shape[1:], dtype=Ei.dtype)
    B.index_add_(0, inverse[:len(ii)], Ei).index_add_(0, inverse[len(ii):], Ej)
    if len(keys) and keys[0] < 0:
        keys, B = keys[1:], B[1:]
    return keys // M, keys % M, B


def _subtract_depth_coupling(H_blocks, B, slot_k, slot_var, Cinv, M):
    """H_blocks (M*M, 6, 6) minus, for every depth map k, B_k^T diag(Cinv_k) B_k over k's slots
    (B: (slots, n, 6), grouped by slot_k ascending, as _coupling_slots returns them)."""
    first = torch.searchsorted(slot_k, slot_k)  # each slot's rank among its depth map's slots
    rank = torch.arange(len(slot_k)) - first
    S_max = int(rank.max()) + 1 if len(rank) else 0
    maps = torch.unique(slot_k)
    n = B.shape[1]
    for c in range(0, len(maps), SCHUR_CHUNK):
        chunk = maps[c:c + SCHUR_CHUNK]
        mask = (slot_k >= chunk[0]) & (slot_k <= chunk[-1])
        row = torch.searchsorted(chunk, slot_k[mask])  # the slot's depth map within the chunk
        X = torch.zeros(len(chunk), n, S_max, 6, dtype=B.dtype)
        X[row, :, rank[mask]] = B[mask]
        X = X.reshape(len(chunk), n, 6 * S_max)
        blocks = ((X * Cinv[chunk][..., None]).transpose(1, 2) @ X).reshape(len(chunk), S_max, 6, S_max, 6)
        # every (slot p, slot q) pair on the same depth map
        r, rk, var = row, rank[mask], slot_var[mask]
        p, q = (r[:, None] == r[None, :]).nonzero(as_tuple=True)
        H_blocks.index_add_(0, var[p] * M + var[q], -blocks[r[p], rk[p], :, rk[q], :])
    return H_blocks


def _solve(A: torch.Tensor, b: torch.Tensor, lm: float, ep: float) -> torch.Tensor | None:
    if A.numel() == 0:
        return torch.zeros(0, dtype=A.dtype)
    A = 0.5 * (A + A.T)
    A = A + torch.diag(ep + lm * torch.diagonal(A).clamp(min=0))
    L, info = torch.linalg.cholesky_ex(A)
    if int(info) != 0:
        return None
    x = torch.cholesky_solve(b[:, None], L)[:, 0]
    return x if bool(torch.isfinite(x).all()) else None
