"""Dense bundle adjustment (paper Eq. 3).

Variables: keyframe poses G_k (world->camera) and per-pixel inverse depths d_k
on the BA grid. Residuals: for every edge (i, j), the 2-channel difference
between the target coordinates p*_ij (from the update operator) and the
projection of frame i's pixels into frame j, weighted per pixel and channel.
Optionally a prior residual alpha * (d - d_prior) on inverse depth, and a depth-scale
prior: one residual per depth map on the information-weighted mean of log(d / d_prior), which
ties each map's scale (not its shape) to the priors'.

Gauss-Newton / Levenberg-Marquardt; the depths form a block-diagonal system,
eliminated by a Schur complement, so the solve is a dense 6M x 6M system over
the M free poses. Poses marked fixed set the gauge. The per-pixel work of each step is
compiled (backend/ba_kernels.py); this module holds the step's logic in numpy, float64.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import torch

from sginit_ros.backend import ba_kernels as kernels

MIN_DISP, MAX_DISP = 1e-3, 1e3
BACKTRACK = (1.0, 0.5, 0.25)  # step lengths tried before a step is rejected


@dataclass
class BAParams:
    iterations: int = 2
    lm: float = 1e-4  # relative damping of the pose system
    ep: float = 0.1  # absolute damping of the pose system
    depth_damping: float = 1e-3  # keeps unobserved depths where they are
    prior_weight: float = 0.0  # alpha of the inverse-depth prior residual
    scale_weight: float = 0.0  # beta of the depth-scale prior, per pixel of a depth map
    huber_px: float = 0.0  # > 0: Huber loss on each pixel's residual (BA-grid px), else least squares
    motion_only: bool = False
    threads: int = 1  # > 1: a step's linearisation and costs split over two threads (the same numbers)


@dataclass
class BAReport:
    cost_before: float
    cost_after: float
    iterations: int
    rejected_steps: int = 0
    skipped: bool = False
    notes: list[str] = field(default_factory=list)
    # the pose system of the last step (the Schur complement over depths; 6M x 6M, undamped), and each of
    # its M poses' index: the information the window has on its free poses (covariance.py)
    pose_information: np.ndarray | None = None
    free: np.ndarray | None = None


def log_depth_information(poses, disps, intrinsics, ii, jj, weights, grid=None) -> torch.Tensor:
    """(N, h w) how strongly the flows pin each pixel's log inverse depth: sum over the edges
    leaving its map of weight * |d coords / d log d|^2. (Confidence alone is high where flow is
    sure but parallax is small, e.g. far away, and says nothing of depth there.)"""
    N, h, w = disps.shape
    G, ii_n, jj_n = _np(poses), _index(ii), _index(jj)
    W = _np(weights).reshape(len(ii_n), h * w, 2)
    info = kernels.depth_information(kernels.relative_poses(G, ii_n, jj_n), _np(disps).reshape(N, h * w), ii_n,
                                     _np(intrinsics).reshape(4), h, w, W, N)
    return torch.from_numpy(info).to(disps.dtype)


@dataclass
class ScalePrior:
    """Per depth map k, the residual sqrt(beta n) * sum_p u_kp log(d_kp / q_kp): q the priors'
    inverse depth, u the flows' information on log d_kp (log_depth_information) normalised to sum
    1, n the pixels of a map. So it weighs the pixels whose depth the flows determine, and holds
    the map's scale, not its shape. Its Jacobian in d_k is one row: a rank-1 term of k's block."""
    target: torch.Tensor  # (N, n) q, 1 where a map has none
    u: torch.Tensor  # (N, n) normalised information, 0 where a map has no prior
    sqrt_beta: float

    @classmethod
    def build(cls, target: torch.Tensor, information: torch.Tensor, beta: float) -> "ScalePrior | None":
        """None when no map with a prior has information."""
        N, n = target.shape[0], target[0].numel()
        q = target.reshape(N, n)
        ok = torch.isfinite(q) & (q > 0)
        info = information.reshape(N, n) * ok
        total = info.sum(1, keepdim=True)
        if not bool((total > 0).any()):
            return None
        u = torch.where(total > 0, info / total.clamp(min=1e-30), torch.zeros_like(info))
        return cls(torch.where(ok, q, torch.ones_like(q)), u, (beta * n) ** 0.5)

    def mean_log_ratio(self, disps: torch.Tensor) -> torch.Tensor:
        """(N,) each map's weighted mean of log(d / q), 0 for maps without a prior."""
        d = disps.reshape(self.u.shape)
        return (self.u * torch.log(d / self.target)).sum(1)

    def residual(self, disps: torch.Tensor) -> torch.Tensor:
        return self.sqrt_beta * self.mean_log_ratio(disps)

    def jacobian(self, disps: torch.Tensor) -> torch.Tensor:
        """(N, n) each map's residual row."""
        return self.sqrt_beta * self.u / disps.reshape(self.u.shape)


@lru_cache(maxsize=None)
def helper_thread() -> ThreadPoolExecutor:
    """The second thread of a two-thread BA step (the kernels release the GIL)."""
    return ThreadPoolExecutor(1, thread_name_prefix="ba")


def _numpy(t) -> np.ndarray:
    """A tensor's or array's numpy view (on the CPU)."""
    return t.detach().cpu().numpy() if isinstance(t, torch.Tensor) else np.asarray(t)


def _np(t) -> np.ndarray:
    """A float64 C-contiguous numpy view (or copy) of a tensor or array."""
    return np.ascontiguousarray(_numpy(t), dtype=np.float64)


def _float_np(t) -> np.ndarray:
    """A C-contiguous numpy view (or copy) of a tensor or array, float32 if it is, else float64."""
    a = _numpy(t)
    return np.ascontiguousarray(a, dtype=np.float32 if a.dtype == np.float32 else np.float64)


def _index(t) -> np.ndarray:
    return np.ascontiguousarray(_numpy(t), dtype=np.int64).reshape(-1)


def se3_exp_np(xi: np.ndarray) -> np.ndarray:
    """(M, 6) -> (M, 4, 4), geometry/lie.py's se3_exp in numpy."""
    tau, phi = xi[:, :3], xi[:, 3:]
    theta = np.linalg.norm(phi, axis=1)
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1 - t2 / 6, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24, (1 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6 - t2 / 120, (t - np.sin(t)) / (t * t * t))
    W = np.zeros((len(xi), 3, 3))
    W[:, 0, 1], W[:, 0, 2], W[:, 1, 0] = -phi[:, 2], phi[:, 1], phi[:, 2]
    W[:, 1, 2], W[:, 2, 0], W[:, 2, 1] = -phi[:, 0], -phi[:, 1], phi[:, 0]
    WW = W @ W
    eye = np.eye(3)
    T = np.zeros((len(xi), 4, 4))
    T[:, :3, :3] = eye + a[:, None, None] * W + b[:, None, None] * WW
    T[:, :3, 3] = ((eye + b[:, None, None] * W + c[:, None, None] * WW) @ tau[:, :, None])[..., 0]
    T[:, 3, 3] = 1
    return T


@dataclass
class _Problem:
    """One dense_ba call's fixed inputs, in numpy."""
    K: np.ndarray
    h: int
    w: int
    ii: np.ndarray
    jj: np.ndarray
    targets: np.ndarray  # (E, n, 2)
    weights: np.ndarray  # (E, n, 2), 0 where a target is broken
    var: np.ndarray  # (N,) free-pose index, -1 for fixed poses
    free: np.ndarray
    edge_start: np.ndarray  # CSR of the edges by source map
    edge_order: np.ndarray
    params: BAParams
    prior: np.ndarray | None  # (N, n), where prior_ok
    prior_ok: np.ndarray | None
    alpha: float
    scale: tuple | None  # (q, u, sqrt_beta) of the depth-scale prior, numpy (N, n)


def _problem(G: np.ndarray, D: np.ndarray, h: int, w: int, intrinsics, ii, jj, targets, weights, fixed,
             params: BAParams, prior=None, scale_prior=None) -> _Problem:
    """dense_ba's fixed inputs in numpy (G (N, 4, 4), D (N, n) the current estimate)."""
    N, n = D.shape
    ii_n, jj_n = _index(ii), _index(jj)
    E = len(ii_n)
    # Targets and weights keep a float32 caller's dtype: the kernels widen each value to float64
    # exactly before any arithmetic, so the result is the float64 one, and a global BA's two
    # (E, n, 2) arrays take half the memory
    T = _float_np(targets).reshape(E, n, 2)  # (read only: the caller's array, or a view of it)
    W = np.nan_to_num(_float_np(weights).reshape(E, n, 2), nan=0.0, posinf=0.0)  # (a copy: clipped in place)
    np.clip(W, 0, None, out=W)
    bad = ~np.isfinite(T)
    if bad.any():  # a broken target gets no say instead of poisoning the whole system
        W[bad] = 0.0
        T = np.nan_to_num(T, nan=0.0, posinf=0.0, neginf=0.0)  # (a copy)
    K = _np(intrinsics).reshape(4)
    fixed_n = _np(fixed).astype(bool).reshape(N)
    var = np.full(N, -1, np.int64)
    free = np.flatnonzero(~fixed_n)
    var[free] = np.arange(len(free))
    order = np.argsort(ii_n, kind="stable")
    edge_start = np.searchsorted(ii_n[order], np.arange(N + 1)).astype(np.int64)
    alpha = params.prior_weight if prior is not None else 0.0
    prior_n = prior_ok = None
    if alpha > 0:
        prior_n = _np(prior).reshape(N, n)
        prior_ok = np.isfinite(prior_n) & (prior_n > 0)
    scale = None
    if scale_prior is not None and params.scale_weight > 0 and not params.motion_only:
        info = kernels.depth_information(kernels.relative_poses(G, ii_n, jj_n), D, ii_n, K, h, w, W, N)
        term = ScalePrior.build(torch.from_numpy(_np(scale_prior).reshape(N, n)), torch.from_numpy(info),
                                params.scale_weight)
        if term is not None:
            scale = (term.target.numpy(), term.u.numpy(), term.sqrt_beta)
    return _Problem(K, h, w, ii_n, jj_n, T, W, var, free, edge_start, order.astype(np.int64), params, prior_n,
                    prior_ok, alpha, scale)


def _split(problem: _Problem) -> int | None:
    """The depth map where a two-thread step splits the edges in half (by the edges leaving each
    map), or None where one thread does it all (params.threads 1, a motion-only or one-map window)."""
    p = problem
    N = len(p.edge_start) - 1
    if p.params.threads < 2 or p.params.motion_only or N < 2:
        return None
    return int(min(max(np.searchsorted(p.edge_start, p.edge_start[-1] / 2), 1), N - 1))


def _cost(problem: _Problem, G: np.ndarray, D: np.ndarray) -> float:
    p = problem
    Gji = kernels.relative_poses(G, p.ii, p.jj)
    args = (Gji, D, p.ii, p.K, p.h, p.w, p.targets, p.weights, p.params.huber_px)
    split = _split(p)
    if split is None:
        per_edge = kernels.edge_costs(*args, np.arange(len(p.ii)))
    else:  # (the edges leaving the first maps on the second thread; summed in edge order either way)
        o = p.edge_order
        e = int(p.edge_start[split])
        first = helper_thread().submit(kernels.edge_costs, *args, o[:e])
        rest = kernels.edge_costs(*args, o[e:])
        per_edge = np.empty(len(o))
        per_edge[o] = np.concatenate([first.result(), rest])
    cost = float(per_edge.sum())
    if p.alpha > 0:
        diff = (D - p.prior)[p.prior_ok]
        cost += p.alpha * float((diff * diff).sum())
    if p.scale is not None:
        q, u, sqrt_beta = p.scale
        r = sqrt_beta * (u * np.log(D / q)).sum(1)
        cost += float((r * r).sum())
    return cost


def _solve(A: np.ndarray, b: np.ndarray, lm: float, ep: float) -> np.ndarray | None:
    if A.size == 0:
        return np.zeros(0)
    A = 0.5 * (A + A.T)
    A = A + np.diag(ep + lm * np.clip(np.diagonal(A), 0, None))
    try:
        L = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        return None
    x = np.linalg.solve(L.T, np.linalg.solve(L, b))
    return x if bool(np.isfinite(x).all()) else None


def _linearize(problem: _Problem, Gji: np.ndarray, D: np.ndarray, var_i, var_j):
    """kernels.linearize_maps over every map, split over two threads where _split says so:
    (Hjj, gj, C, bz, B, slot_var)."""
    p = problem
    mo = p.params.motion_only
    slot_var = kernels.coupling_slots(p.edge_start, p.edge_order, var_i, var_j)
    N = len(p.edge_start) - 1
    out = kernels.linearize_outputs(len(p.ii), N, p.h * p.w, slot_var.shape[1], mo)
    args = (Gji, D, p.K, p.h, p.w, p.targets, p.weights, p.params.huber_px, p.edge_start, p.edge_order, var_i,
            var_j, mo, slot_var)
    split = _split(p)
    first = None if split is None else helper_thread().submit(kernels.linearize_maps, *args, 0, split, *out)
    kernels.linearize_maps(*args, split or 0, N, *out)
    if first is not None:
        first.result()
    return (*out, slot_var)


def _gauss_newton_step(problem: _Problem, G: np.ndarray, D: np.ndarray, lm: float):
    """(pose step (6M,), depth step (N, n) or None, pose system) or None for a singular system."""
    p = problem
    M = len(p.free)
    Gji = kernels.relative_poses(G, p.ii, p.jj)
    var_i, var_j = p.var[p.ii], p.var[p.jj]
    Hjj, gj, C, bz, B, slot_var = _linearize(p, Gji, D, var_i, var_j)
    H, g = kernels.assemble_pose_system(Hjj, gj, Gji, var_i, var_j, M)
    if p.params.motion_only:
        dxi = _solve(H, g, lm, p.params.ep)
        return (dxi, None, H) if dxi is not None else None
    C = C * (1 + lm) + p.params.depth_damping
    if p.alpha > 0:
        ok = p.prior_ok.astype(np.float64)
        C += p.alpha * ok
        bz += p.alpha * ok * np.nan_to_num(p.prior - D, nan=0.0)
    N = D.shape[0]
    v, gamma, rank1 = np.zeros_like(C), np.zeros(N), p.scale is not None
    if rank1:  # the scale prior adds a a^T to map k's block: Sherman-Morrison with v = a / diag
        q, u, sqrt_beta = p.scale
        a = sqrt_beta * u / D
        bz -= a * (sqrt_beta * (u * np.log(D / q)).sum(1))[:, None]
        v = a / C
        gamma = 1.0 / (1.0 + (a * v).sum(1))
    Cinv = 1.0 / C
    if not M:
        return np.zeros(0), kernels.back_substitute(B, slot_var, np.zeros(0), Cinv, bz, v, gamma, rank1), H
    S, rhs = kernels.schur_complement(H, g, B, slot_var, Cinv, bz, v, gamma, rank1)
    dxi = _solve(S, rhs, lm, p.params.ep)
    if dxi is None:
        return None
    return dxi, kernels.back_substitute(B, slot_var, dxi, Cinv, bz, v, gamma, rank1), S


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
    N, h, w = disps.shape
    G, D = _np(poses).copy(), _np(disps).reshape(N, h * w).copy()
    problem = _problem(G, D, h, w, intrinsics, ii, jj, targets, weights, fixed, params, prior, scale_prior)
    free = problem.free
    M = len(free)
    report = BAReport(cost_before=_cost(problem, G, D), cost_after=float("nan"), iterations=0)

    def out(G_, D_):
        return (torch.from_numpy(G_).to(poses.dtype), torch.from_numpy(D_.reshape(N, h, w)).to(disps.dtype))

    if not np.isfinite(report.cost_before):
        report.skipped = True
        report.cost_after = report.cost_before
        report.notes.append("non-finite cost at start; BA skipped")
        return (*out(G, D), report)
    lm = params.lm
    cost = report.cost_before
    for _ in range(params.iterations):
        step = _gauss_newton_step(problem, G, D, lm)
        if step is None:
            report.notes.append("singular system; step skipped")
            report.rejected_steps += 1
            lm *= 10
            continue
        dxi, dd, report.pose_information = step
        report.free = free
        # Gauss-Newton overshoots far from the optimum: backtrack before giving up.
        for s in BACKTRACK:
            new_G = G.copy()
            if M:
                new_G[free] = se3_exp_np(s * dxi.reshape(M, 6)) @ G[free]
            new_D = np.clip(D + s * dd, MIN_DISP, MAX_DISP) if dd is not None else D
            new_cost = _cost(problem, new_G, new_D)
            if new_cost == new_cost and new_cost <= cost:
                break
        report.iterations += 1
        if not (new_cost == new_cost) or new_cost > cost:  # NaN, or no descent at any step length
            report.rejected_steps += 1
            lm *= 10
            continue
        G, D, cost = new_G, new_D, new_cost
    report.cost_after = cost
    return (*out(G, D), report)


def induced_flow_of_edges(G: torch.Tensor, disp: torch.Tensor, K: torch.Tensor, ii: torch.Tensor,
                          jj: torch.Tensor) -> np.ndarray:
    """(E, h, w, 2) float32 BA-grid flow the estimate induces on each edge (what the update
    operator starts from)."""
    N, h, w = disp.shape
    ii_n, jj_n = _index(ii), _index(jj)
    coords = kernels.induced_coords(kernels.relative_poses(_np(G), ii_n, jj_n), _np(disp).reshape(N, h * w), ii_n,
                                    _np(K).reshape(4), h, w)
    v, u = np.mgrid[0:h, 0:w]
    grid = np.stack([u, v], -1).reshape(1, h * w, 2).astype(np.float64)
    return (coords - grid).reshape(len(ii_n), h, w, 2).astype(np.float32)
