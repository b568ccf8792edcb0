import numpy as np
import torch

from sginit_ros.data.kitti import KittiOdometry
from sginit_ros.eval.photometric import perturbation
from sginit_ros.training.losses import normal_loss, photometric_error, ranking_loss, scale_invariant_log_loss, ssim
from sginit_ros.training.reprojection import warp_source


def _tensor(image):
    return torch.from_numpy(image).permute(2, 0, 1).float()[None] / 255.0


def test_ssim_is_one_for_identical_images():
    x = torch.rand(1, 3, 16, 16)
    assert torch.allclose(ssim(x, x), torch.ones_like(x), atol=1e-4)
    assert float(photometric_error(x, x).max()) < 1e-4


def test_photometric_loss_small_for_ground_truth_warp_and_larger_when_perturbed(tiny_synth):
    src = KittiOdometry(tiny_synth)
    t = 5
    tgt, nxt = _tensor(src[t].image), _tensor(src[t + 1].image)
    depth = torch.from_numpy(src.depth(t)).float()[None, None]
    valid = depth > 0
    depth = torch.where(valid, depth, torch.full_like(depth, 1000.0))
    K = torch.from_numpy(src.K).float()[None]
    T_gt = np.linalg.inv(src.gt_poses[t + 1]) @ src.gt_poses[t]

    def loss(T):
        warped, in_front = warp_source(nxt, depth, torch.from_numpy(T).float()[None], K)
        return float(photometric_error(warped, tgt)[valid & in_front].mean())

    gt = loss(T_gt)
    assert gt < 0.08
    assert loss(perturbation(2.0) @ T_gt) > 2.0 * gt
    assert loss(perturbation(0.0, 0.3, (1, 0, 0)) @ T_gt) > 1.3 * gt


def test_zero_shot_terms_vanish_for_scaled_ground_truth_and_grow_when_inverted():
    torch.manual_seed(0)
    h, w = 32, 48
    v = torch.arange(h).float()[:, None].expand(h, w)
    depth = (30.0 / (1.0 + v)).expand(1, 1, h, w).contiguous()  # a ground plane
    K = torch.tensor([[40.0, 0, w / 2], [0, 40.0, 0.0], [0, 0, 1]])[None]
    valid = torch.ones_like(depth, dtype=torch.bool)
    assert float(normal_loss(3.0 * depth, depth, valid, K)) < 1e-4
    same = float(ranking_loss(3.0 * depth, depth, valid))
    flipped = float(ranking_loss(1.0 / depth, depth, valid))
    assert flipped > 3 * same
    assert float(scale_invariant_log_loss(3.0 * depth, depth, valid)) < 1e-8
    assert float(scale_invariant_log_loss(1.0 / depth, depth, valid)) > 0.1


def test_ranking_loss_gains_nothing_from_exaggerated_contrast():
    # Same order, stretched log-depth: the raw pair loss preferred it to the truth,
    # which drove the trained maps to both ends of the depth range.
    h, w = 32, 48
    v = torch.arange(h).float()[:, None].expand(h, w)
    depth = (30.0 / (1.0 + v)).expand(1, 1, h, w).contiguous()
    valid = torch.ones_like(depth, dtype=torch.bool)

    def loss(d):
        return float(ranking_loss(d, depth, valid, generator=torch.Generator().manual_seed(3)))

    assert abs(loss(depth ** 3) - loss(depth)) < 1e-4
