"""The DIS update operator's cache: which edges re-run DIS when the estimate moves."""
import cv2
import numpy as np
import pytest

from sginit_ros.data.synthetic import SyntheticSource
from sginit_ros.frontend.dis_operator import DisFlowOperator, DisParams

EDGES = [(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2)]


@pytest.fixture(scope="module")
def images():
    src = SyntheticSource("urban", frames=8, seed=102, size=(96, 320))
    return {k: cv2.cvtColor(src[2 * k].image, cv2.COLOR_RGB2GRAY) for k in range(4)}


@pytest.mark.parametrize("window, pairs_recomputed", [(0, 3), (2, 2)])
def test_recompute_window_keeps_older_edges_cached(images, window, pairs_recomputed):
    op = DisFlowOperator(8, DisParams(recompute_window=window))
    induced = np.zeros((len(EDGES), 12, 40, 2), np.float32)
    first, _ = op.targets(images, EDGES, induced)
    assert op.flow_calls == 6  # one forward and one backward DIS per pair of opposite edges
    moved = induced + 1.0  # every edge's estimate moved 1 BA px: past the recompute threshold
    again, _ = op.targets(images, EDGES, moved)
    assert op.flow_calls == 6 + 2 * pairs_recomputed
    for e, (i, j) in enumerate(EDGES):
        settled = window > 0 and max(i, j) < 2  # older than the newest two keyframes (2 and 3)
        assert np.array_equal(again[e], first[e]) == settled, (i, j)
