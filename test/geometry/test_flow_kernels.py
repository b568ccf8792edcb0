"""The compiled reduction of a flow pair to the BA grid (geometry/flow_kernels.py) against the
numpy / OpenCV path it replaces, on real DIS flows between rendered frames."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.geometry.flow import (_flow_pair_on_grid_numpy, _pool_to_grid_numpy, flow_pair_on_grid, full_grid,
                                      make_dis, pool_to_grid)

# (tight enough to catch any change of formula; the kernels reproduce the OpenCV path to the last
# bit on the CPUs measured, RESULTS.md, which a test on an unknown CPU need not insist on)
ATOL = 1e-6


@pytest.fixture(scope="module")
def flows():
    """Forward and backward DIS flows over gaps of 1 and 4 frames (4: far parts leave the image)."""
    src = SyntheticSource("fast", frames=6, seed=103, size=(96, 320))
    grey = [np.ascontiguousarray(cv2.cvtColor(src[k].image, cv2.COLOR_RGB2GRAY)) for k in range(5)]
    dis = make_dis("medium")
    return [(grey[0], grey[g], dis.calc(grey[0], grey[g], None), dis.calc(grey[g], grey[0], None)) for g in (1, 4)]


@pytest.mark.parametrize("s", [8, 4, 3])
def test_compiled_reduction_gives_the_numpy_paths_targets_and_weights(flows, s):
    for a, b, f_ab, f_ba in flows:
        size = (a.shape[0] // s * s, a.shape[1] // s * s)  # (a size s divides: where the kernels run)
        a, b, f_ab, f_ba = (np.ascontiguousarray(x[:size[0], :size[1]]) for x in (a, b, f_ab, f_ba))
        target, weight = flow_pair_on_grid(a, b, f_ab, f_ba, 0.5, 12.0, s)
        ref_target, ref_weight = _flow_pair_on_grid_numpy(a, b, f_ab, f_ba, 0.5, 12.0, s)
        assert target.shape == (size[0] // s, size[1] // s, 2) and target.dtype == np.float32
        np.testing.assert_allclose(target, ref_target, rtol=0, atol=ATOL)
        np.testing.assert_allclose(weight, ref_weight, rtol=0, atol=ATOL)
        # both confidence terms matter: the weights are neither all ones nor all zeros
        assert 0.05 < float(weight.mean()) < 0.95
    # a tighter forward-backward sigma lowers the weights the same way in both paths
    a, b, f_ab, f_ba = flows[1]
    low = flow_pair_on_grid(a, b, f_ab, f_ba, 0.1, 12.0, 8)[1]
    assert low.mean() < flow_pair_on_grid(a, b, f_ab, f_ba, 0.5, 12.0, 8)[1].mean()
    np.testing.assert_allclose(low, _flow_pair_on_grid_numpy(a, b, f_ab, f_ba, 0.1, 12.0, 8)[1], rtol=0, atol=ATOL)


@pytest.mark.parametrize("s", [8, 5, 2])
def test_pooling_keeps_the_plain_mean_flow_where_a_block_has_no_confidence(s):
    rng = np.random.default_rng(4)
    h, w = 6 * s, 10 * s
    xy = (full_grid(h, w) + rng.normal(0, 3, (h, w, 2))).astype(np.float32)
    conf = rng.random((h, w)).astype(np.float32)
    conf[:3 * s, :4 * s] = 0  # (whole blocks without confidence)
    target, weight = pool_to_grid(xy, conf, s)
    ref_target, ref_weight = _pool_to_grid_numpy(xy, conf, s)
    np.testing.assert_allclose(target, ref_target, rtol=0, atol=ATOL)
    np.testing.assert_allclose(weight, ref_weight, rtol=0, atol=ATOL)
    assert np.all(weight[:3, :4] == 0) and np.all(weight[3:, 4:] > 0)
    # there, the target is the block centre plus the block's mean flow
    mean_flow = (xy[:s, :s] - full_grid(h, w)[:s, :s]).reshape(-1, 2).mean(0) / s
    np.testing.assert_allclose(target[0, 0], mean_flow, atol=1e-5)
