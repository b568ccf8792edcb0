from __future__ import annotations

import pytest

from sginit_ros.data.kitti_writer import write_synthetic_kitti


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """A 12-frame synthetic drive at 64x192 with ground-truth depth, in the KITTI layout."""
    root = tmp_path_factory.mktemp("tiny_synth")
    write_synthetic_kitti(root, dict(preset="urban", frames=12, seed=4242, size=(64, 192)), workers=1)
    return root
