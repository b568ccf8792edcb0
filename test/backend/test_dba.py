"""Dense BA recovers ground truth from exact correspondences after a perturbed start."""
import pytest
import torch

from sginit_ros.backend.dba import BAParams, dense_ba
from sginit_ros.geometry.lie import se3_exp, se3_inv, se3_log
from sginit_ros.geometry.projective import project_edges

D = torch.float64


def _scene(N=5, h=24, w=80):
    K = torch.tensor([46.4, 46.1, 39.5, 11.5], dtype=D)
    xi = torch.zeros(N, 6, dtype=D)
    xi[:, 2] = -torch.arange(N, dtype=D)  # 1 m forward per keyframe
    xi[:, 4] = 0.02 * torch.arange(N, dtype=D)  # and turning
    G = se3_exp(xi)
    v, u = torch.meshgrid(torch.arange(h, dtype=D), torch.arange(w, dtype=D), indexing="ij")
    depth = 5 + 10 * v / h + 3 * torch.sin(u / 10)
    disp = (1 / depth).expand(N, h, w).clone()
    pairs = [(i, j) for i in range(N) for j in range(N) if i != j and abs(i - j) <= 2]
    ii = torch.tensor([p[0] for p in pairs])
    jj = torch.tensor([p[1] for p in pairs])
    proj = project_edges(G[ii], G[jj], disp[ii], K)
    c = proj.coords
    inside = proj.valid & (c[..., 0] >= 0) & (c[..., 0] <= w - 1) & (c[..., 1] >= 0) & (c[..., 1] <= h - 1)
    weights = inside[..., None].to(D).expand(-1, -1, -1, 2).clone()
    return K, G, disp, ii, jj, c, weights


def test_recovers_poses_and_depths():
    K, G, disp, ii, jj, targets, weights = _scene()
    g = torch.Generator().manual_seed(0)
    fixed = torch.tensor([True, True, False, False, False])  # two poses fix gauge and scale
    G0 = G.clone()
    G0[2:] = se3_exp(torch.randn(3, 6, dtype=D, generator=g) * 0.03) @ G[2:]
    d0 = disp * (1 + 0.3 * torch.randn(disp.shape, dtype=D, generator=g).clamp(-2, 2)) * 1.3
    Gr, dr = G0, d0
    for _ in range(10):
        Gr, dr, report = dense_ba(Gr, dr, K, ii, jj, targets, weights, fixed, BAParams(iterations=2))
    assert report.cost_after < 1e-8 * (1 + report.cost_before)
    assert se3_log(Gr @ se3_inv(G)).abs().max() < 1e-6
    observed = torch.zeros_like(disp, dtype=torch.bool).index_put_((ii,), weights[..., 0] > 0, accumulate=True)
    assert ((dr - disp) / disp)[observed].abs().max() < 1e-4
    start = se3_log(G0 @ se3_inv(G)).abs().max()
    assert start > 1e-2  # the start really was perturbed


def test_prior_pulls_unobserved_depth():
    K, G, disp, ii, jj, targets, weights = _scene()
    prior = torch.full_like(disp, 0.25)
    _, dr, _ = dense_ba(G, disp.clone(), K, ii, jj, targets, torch.zeros_like(weights),
                        torch.ones(5, dtype=torch.bool), BAParams(iterations=3, prior_weight=1.0), prior=prior)
    assert (dr - 0.25).abs().max() < 0.02


@pytest.mark.parametrize("scale_weight", [0.0, 1.0])
def test_the_scale_prior_holds_the_map_at_the_priors_scale(scale_weight):
    """Flows cannot tell a map from the same map 1.3x larger. With only the first pose fixed,
    the BA from the larger map keeps it; the scale prior brings every depth map back to the
    prior's scale, and the translations with it, without taking the prior's shape."""
    K, G, disp, ii, jj, targets, weights = _scene()
    fixed = torch.tensor([True, False, False, False, False])
    c0 = -(G[0, :3, :3].T @ G[0, :3, 3])  # (the first camera sits at the origin)
    assert c0.abs().max() < 1e-12
    G_big = G.clone()
    G_big[:, :3, 3] *= 1.3
    prior = disp * (1 + 0.05 * torch.sin(torch.arange(disp.shape[-1], dtype=D)))  # right scale, wrong shape
    Gr, dr = G_big, disp / 1.3
    for _ in range(5):
        params = BAParams(iterations=2, scale_weight=scale_weight)
        Gr, dr, _ = dense_ba(Gr, dr, K, ii, jj, targets, weights, fixed, params, scale_prior=prior)
    observed = torch.zeros_like(disp, dtype=torch.bool).index_put_((ii,), weights[..., 0] > 0, accumulate=True)
    ratio = float(torch.exp(torch.log(dr / disp)[observed].mean()))
    step = float(torch.linalg.norm((Gr[1] @ se3_inv(Gr[0]))[:3, 3]) / torch.linalg.norm((G[1] @ se3_inv(G[0]))[:3, 3]))
    if scale_weight == 0:
        assert abs(ratio * 1.3 - 1) < 0.02 and abs(step / 1.3 - 1) < 0.02
    else:
        assert abs(ratio - 1) < 0.01 and abs(step - 1) < 0.01
        err = ((dr - disp) / disp)[observed].abs()
        assert err.quantile(0.95) < 2e-3  # the flows keep the shape (the prior's is up to 5% off)


def test_never_returns_nan_on_degenerate_input():
    K, G, disp, ii, jj, targets, weights = _scene()
    targets = targets.clone()
    targets[0] = float("nan")
    weights = weights.clone()
    weights[1] = float("nan")
    Gr, dr, report = dense_ba(G, disp, K, ii, jj, targets, weights, torch.tensor([True] + [False] * 4))
    assert torch.isfinite(Gr).all() and torch.isfinite(dr).all()
    assert not report.skipped and report.cost_after < 1e-12  # the other edges still count, at the optimum
    Gz, dz, rep = dense_ba(G, disp, K, ii, jj, targets, torch.zeros_like(weights), torch.zeros(5, dtype=torch.bool))
    assert torch.isfinite(Gz).all() and torch.isfinite(dz).all()


def test_huber_loss_resists_confident_outliers_that_least_squares_follows():
    K, G, disp, ii, jj, targets, weights = _scene()
    g = torch.Generator().manual_seed(1)
    # 10% of the targets are confident but wrong by 3-8 BA px (DIS at large motion)
    bad = torch.rand(targets.shape[:-1], generator=g) < 0.1
    shift = (3 + 5 * torch.rand(targets.shape, generator=g, dtype=D)) * torch.sign(torch.randn(targets.shape, generator=g, dtype=D))
    corrupted = torch.where(bad[..., None], targets + shift, targets)
    fixed = torch.tensor([True, True, False, False, False])
    G0 = G.clone()
    G0[2:] = se3_exp(torch.randn(3, 6, dtype=D, generator=g) * 0.01) @ G[2:]

    def pose_error(huber):
        Gr, dr = G0, disp.clone()
        for _ in range(10):
            Gr, dr, _ = dense_ba(Gr, dr, K, ii, jj, corrupted, weights, fixed, BAParams(iterations=2, huber_px=huber))
        return float(se3_log(Gr @ se3_inv(G)).abs().max())

    least_squares, huber = pose_error(0.0), pose_error(0.5)
    assert huber < 0.25 * least_squares, (least_squares, huber)


def test_the_result_does_not_depend_on_the_order_of_the_edges():
    """The step is reduced per depth map in map order, whatever order the caller lists the edges in."""
    K, G, disp, ii, jj, targets, weights = _scene(N=7)
    g = torch.Generator().manual_seed(1)
    G0 = G.clone()
    G0[1:] = se3_exp(torch.randn(6, 6, dtype=D, generator=g) * 0.03) @ G[1:]
    fixed = torch.tensor([True] + [False] * 6)
    perm = torch.randperm(len(ii), generator=g)
    a = dense_ba(G0, disp * 1.2, K, ii, jj, targets, weights, fixed, BAParams(iterations=3))
    b = dense_ba(G0, disp * 1.2, K, ii[perm], jj[perm], targets[perm], weights[perm], fixed, BAParams(iterations=3))
    assert torch.allclose(a[0], b[0], atol=1e-12) and torch.allclose(a[1], b[1], rtol=1e-11)
    assert not torch.equal(a[0], G0)  # (it moved)


@pytest.mark.parametrize("scale_weight", [0.0, 2.0])
def test_a_gauss_newton_step_solves_the_full_normal_equations(scale_weight):
    """The Schur-complement step (slots per depth map, fixed poses left out) equals the solve of
    the whole (6M + N h w) system, built here from project_edges' per-pixel Jacobians; with the
    depth-scale prior, each map's residual row is one more row of that system."""
    from sginit_ros.backend import dba

    N, h, w = 5, 6, 10
    K, G, disp, ii, jj, targets, weights = _scene(N=N, h=h, w=w)
    g = torch.Generator().manual_seed(3)
    G0 = G.clone()
    G0[1:] = se3_exp(torch.randn(N - 1, 6, dtype=D, generator=g) * 0.02) @ G[1:]
    d0 = disp * (1 + 0.1 * torch.rand(disp.shape, dtype=D, generator=g))
    weights = weights * (0.5 + torch.rand(weights.shape, dtype=D, generator=g))
    fixed = torch.tensor([True, False, True, False, False])  # a fixed pose inside the graph too
    free = (~fixed).nonzero().flatten()
    var = torch.full((N,), -1, dtype=torch.long)
    var[free] = torch.arange(len(free))
    M, n = len(free), h * w
    params = BAParams(lm=0.0, ep=1e-10, depth_damping=1e-10, scale_weight=scale_weight)
    q = disp * torch.exp(0.2 * torch.randn(N, 1, 1, dtype=D, generator=g))  # each map's prior off in scale
    q[2] = float("nan")  # (a map without one)
    info = dba.log_depth_information(G0, d0, K, ii, jj, weights)
    scale = dba.ScalePrior.build(q, info, scale_weight) if scale_weight > 0 else None
    G_n, d_n = G0.numpy().copy(), d0.reshape(N, n).numpy().copy()
    problem = dba._problem(G_n, d_n, h, w, K, ii, jj, targets, weights, fixed, params,
                           scale_prior=q if scale_weight > 0 else None)
    dxi, dd = (torch.from_numpy(x) for x in dba._gauss_newton_step(problem, G_n, d_n, 0.0)[:2])

    proj = project_edges(G0[ii], G0[jj], d0[ii], K, jacobians=True)
    J = torch.zeros(len(ii), n, 2, 6 * M + N * n, dtype=D)
    for e, (i, j) in enumerate(zip(ii.tolist(), jj.tolist())):
        for k, Jk in ((i, proj.J_i[e]), (j, proj.J_j[e])):
            if var[k] >= 0:
                J[e, :, :, 6 * var[k]:6 * var[k] + 6] = Jk.reshape(n, 2, 6)
        J[e, torch.arange(n), :, 6 * M + i * n + torch.arange(n)] = proj.J_d[e].reshape(n, 2)
    W = (weights * proj.valid[..., None]).reshape(-1)
    J = J.reshape(-1, 6 * M + N * n)
    r = (targets - proj.coords).reshape(-1)
    H = J.T @ (W[:, None] * J) + 1e-10 * torch.eye(J.shape[1], dtype=D)
    b = J.T @ (W * r)
    if scale is not None:  # rows of sqrt(beta n) sum_p u_p log(d_p / q_p), towards 0
        rows = torch.zeros(N, 6 * M + N * n, dtype=D)
        for k in range(N):
            rows[k, 6 * M + k * n:6 * M + (k + 1) * n] = scale.jacobian(d0)[k]
        H = H + rows.T @ rows
        b = b - rows.T @ scale.residual(d0)
    full = torch.linalg.solve(H, b)
    assert torch.allclose(dxi, full[:6 * M], rtol=1e-6, atol=1e-9)
    assert torch.allclose(dd.reshape(-1), full[6 * M:], rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("scale_weight", [0.0, 2.0])
def test_float32_targets_and_weights_give_the_float64_result_to_the_last_bit(scale_weight):
    """The update operator's float32 targets and weights go into the BA as they are (a global BA's
    float64 copies cost tens of MB): the kernels widen each value exactly, so the poses and depths
    are those of the same values in float64, bit for bit, broken targets included; the caller's
    arrays are left as they were."""
    K, G, disp, ii, jj, targets, weights = _scene()
    g = torch.Generator().manual_seed(2)
    t32 = (targets + 0.3 * torch.randn(targets.shape, generator=g, dtype=D)).float()
    w32 = (weights * torch.rand(weights.shape, generator=g, dtype=D)).float()
    t32[0, 3, 5] = float("nan")
    w32[1, 2, 7] = float("inf")
    t_before, w_before = t32.clone(), w32.clone()
    G0 = G.clone()
    G0[1:] = se3_exp(torch.randn(4, 6, dtype=D, generator=g) * 0.02) @ G[1:]
    fixed = torch.tensor([True] + [False] * 4)
    params = BAParams(iterations=3, scale_weight=scale_weight)
    scale_prior = disp * 1.1 if scale_weight else None
    a = dense_ba(G0, disp * 1.2, K, ii, jj, t32, w32, fixed, params, scale_prior=scale_prior)
    b = dense_ba(G0, disp * 1.2, K, ii, jj, t32.double(), w32.double(), fixed, params, scale_prior=scale_prior)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert a[2].cost_after == b[2].cost_after < a[2].cost_before and not torch.equal(a[0], G0)
    assert torch.equal(t32.nan_to_num(nan=7.0), t_before.nan_to_num(nan=7.0)) and torch.equal(w32, w_before)
