"""SE(3) maps and the analytic Jacobians of the induced flow against finite differences."""
import torch

from sginit_ros.geometry.lie import se3_adjoint, se3_exp, se3_interpolate, se3_inv, se3_log, se3_orthonormalize
from sginit_ros.geometry.projective import frame_distance, induced_flow, project_edges

D = torch.float64


def test_exp_log_round_trip_up_to_pi():
    g = torch.Generator().manual_seed(0)
    xi = torch.randn(500, 6, dtype=D, generator=g)
    xi[:, 3:] *= torch.rand(500, 1, dtype=D, generator=g) * 3.1 / xi[:, 3:].norm(dim=1, keepdim=True)
    assert (se3_log(se3_exp(xi)) - xi).abs().max() < 1e-9
    tiny = xi * 1e-8
    assert (se3_log(se3_exp(tiny)) - tiny).abs().max() < 1e-15


def test_inverse_adjoint_interpolation():
    T = se3_exp(torch.randn(4, 6, dtype=D) * 0.5)
    assert torch.allclose(T @ se3_inv(T), torch.eye(4, dtype=D).expand(4, 4, 4), atol=1e-12)
    e = torch.randn(4, 6, dtype=D) * 1e-4
    lhs = se3_exp((se3_adjoint(T) @ e[..., None])[..., 0])
    assert torch.allclose(lhs, T @ se3_exp(e) @ se3_inv(T), atol=1e-10)
    mid = se3_interpolate(T[0], T[1], 0.5)
    assert torch.allclose(se3_interpolate(T[0], mid, 2.0), T[1], atol=1e-9)


def _scene(E=3, h=4, w=5):
    g = torch.Generator().manual_seed(1)
    Gi = se3_exp(torch.randn(E, 6, dtype=D, generator=g) * 0.2)
    Gj = se3_exp(torch.randn(E, 6, dtype=D, generator=g) * 0.2)
    d = torch.rand(E, h, w, dtype=D, generator=g) * 0.5 + 0.2
    K = torch.tensor([50.0, 52.0, 2.0, 1.5], dtype=D)
    return Gi, Gj, d, K


def test_jacobians_match_finite_differences():
    Gi, Gj, d, K = _scene()
    p = project_edges(Gi, Gj, d, K, jacobians=True)
    assert p.valid.all()
    eps = 1e-6
    for which, J in (("i", p.J_i), ("j", p.J_j)):
        for k in range(6):
            e = torch.zeros(len(Gi), 6, dtype=D)
            e[:, k] = eps
            if which == "i":
                plus = project_edges(se3_exp(e) @ Gi, Gj, d, K).coords
                minus = project_edges(se3_exp(-e) @ Gi, Gj, d, K).coords
            else:
                plus = project_edges(Gi, se3_exp(e) @ Gj, d, K).coords
                minus = project_edges(Gi, se3_exp(-e) @ Gj, d, K).coords
            assert ((plus - minus) / (2 * eps) - J[..., k]).abs().max() < 1e-5, (which, k)
    plus = project_edges(Gi, Gj, d + eps, K).coords
    minus = project_edges(Gi, Gj, d - eps, K).coords
    assert ((plus - minus) / (2 * eps) - p.J_d).abs().max() < 1e-5


def test_identity_pose_induces_zero_flow_and_pure_rotation_ignores_depth():
    Gi, _, d, K = _scene()
    assert induced_flow(Gi, Gi, d, K).abs().max() < 1e-9
    R = torch.zeros(3, 6, dtype=D)
    R[:, 4] = 0.05
    Gj = se3_exp(R) @ Gi
    f1 = induced_flow(Gi, Gj, d, K)
    f2 = induced_flow(Gi, Gj, d * 3, K)
    assert (f1 - f2).abs().max() < 1e-9 and f1.abs().max() > 1.0


def test_frame_distance_counts_rotation_by_beta_and_is_symmetric():
    h, w = 12, 16
    K = torch.tensor([10.0, 10.0, 8.0, 6.0], dtype=D)
    d = torch.full((h, w), 0.5, dtype=D)
    eye = torch.eye(4, dtype=D)
    assert frame_distance(eye, eye, d, d, K) < 1e-12
    turn = torch.zeros(6, dtype=D)
    turn[4] = 0.05
    G_rot = se3_exp(turn[None])[0]
    full = frame_distance(eye, G_rot, d, d, K, beta=1.0)
    assert full > 0.3 and abs(frame_distance(eye, G_rot, d, d, K, beta=0.3) - 0.3 * full) < 1e-9  # no baseline
    step = torch.zeros(6, dtype=D)
    step[0] = 0.2
    G_step = se3_exp(step[None])[0]
    a = frame_distance(eye, G_step, d, d, K)
    assert a > 0.5 and abs(a - frame_distance(G_step, eye, d, d, K)) < 1e-9
    assert frame_distance(eye, G_step, 2 * d, 2 * d, K) > 1.9 * a  # nearer scene, more parallax


def test_orthonormalize_restores_a_rotation_that_repeated_composition_would_blow_up():
    xi = torch.tensor([[0.3, -0.1, 0.2, 0.1, -0.4, 0.25]], dtype=D)
    T = se3_exp(xi)[0]
    bad = T.clone()
    bad[:3, :3] *= 1 + 1e-6  # the drift of many compositions
    bad[0, 1] += 1e-6
    fixed = se3_orthonormalize(bad)
    R = fixed[:3, :3]
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=D), atol=1e-12) and abs(float(torch.linalg.det(R)) - 1) < 1e-12
    assert torch.allclose(fixed, T, atol=1e-5) and torch.equal(fixed[:3, 3], bad[:3, 3])
    # the mapper's correction of late keyframes, G @ G_old^-1 @ G_new, where each corrected
    # pose is the next one's reference: the error triples per round unless projected back
    drift, kept = bad, bad
    for _ in range(10):
        drift = drift @ se3_inv(drift) @ drift
        kept = se3_orthonormalize(kept @ se3_inv(kept) @ kept)
    assert abs(float(torch.linalg.det(drift[:3, :3])) - 1) > 0.1
    assert abs(float(torch.linalg.det(kept[:3, :3])) - 1) < 1e-12
