"""Dense BA recovers ground truth from exact correspondences after a perturbed start."""
import torch

from sginit_ros.frontend.dba import BAParams, dense_ba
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


def test_the_schur_complement_in_chunks_sums_the_same(monkeypatch):
    """A global BA assembles its Schur complement in chunks of slot pairs (bounded memory);
    the result must be the one-step assembly's, bit for bit (index_add_ keeps source order)."""
    from sginit_ros.frontend import dba

    K, G, disp, ii, jj, targets, weights = _scene(N=7)
    g = torch.Generator().manual_seed(1)
    G0 = G.clone()
    G0[1:] = se3_exp(torch.randn(6, 6, dtype=D, generator=g) * 0.03) @ G[1:]
    fixed = torch.tensor([True] + [False] * 6)
    results = {}
    for chunk in (100000, 7):
        monkeypatch.setattr(dba, "SCHUR_CHUNK", chunk)
        results[chunk] = dense_ba(G0, disp * 1.2, K, ii, jj, targets, weights, fixed, BAParams(iterations=3))
    assert torch.equal(results[7][0], results[100000][0]) and torch.equal(results[7][1], results[100000][1])
    assert not torch.equal(results[7][0], G0)  # (it moved)
