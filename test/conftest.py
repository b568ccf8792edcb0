"""Shared fixtures. Every test run gets its own ROS_DOMAIN_ID (held by a file
lock for the whole run) and localhost-only discovery, so parallel runs on one
machine never cross-talk. Subprocesses inherit the environment."""
from __future__ import annotations

import fcntl
import os
import random
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
_DOMAIN_LOCK = None


def _claim_domain_id() -> int:
    global _DOMAIN_LOCK
    ids = list(range(1, 101))
    random.Random(os.getpid()).shuffle(ids)
    for domain in ids:
        f = open(f"/tmp/sginit_ros_test_domain_{domain}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _DOMAIN_LOCK = f  # held until the interpreter exits
        return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..100")


def pytest_configure(config):
    os.environ["ROS_DOMAIN_ID"] = str(_claim_domain_id())
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # one worker per core (make test runs two): a worker's own thread pools would only
        # compete with the other worker's (set before torch is imported; subprocesses inherit it)
        os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_report_header(config):
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} (localhost-only discovery)"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def kitti_seq_a(shared_data) -> Path:
    return shared_data / "kitti_seq_a"


@pytest.fixture(scope="session")
def venv_bin() -> Path:
    """Folder of the console scripts of the interpreter running the tests."""
    return Path(sys.executable).parent


@pytest.fixture(scope="session")
def tiny_synth(tmp_path_factory):
    """A 12-frame synthetic drive at 64x192 with ground-truth depth, in the KITTI layout."""
    from sginit_ros.data.kitti_writer import write_synthetic_kitti

    root = tmp_path_factory.mktemp("tiny_synth")
    write_synthetic_kitti(root, dict(preset="urban", frames=12, seed=4242, size=(64, 192)), workers=1)
    return root


@pytest.fixture(scope="session", autouse=True)
def _own_cache_dir(tmp_path_factory):
    """Exported priors graphs (priors/runtime.py) go to this run's temporary folder, not ~/.cache."""
    os.environ["SGINIT_CACHE_DIR"] = str(tmp_path_factory.mktemp("sginit-cache"))


@pytest.fixture(autouse=True)
def _seeded_random():
    """Every test starts from the same random state, whichever tests its worker ran before (with
    pytest-xdist the order differs from run to run)."""
    import numpy as np
    import torch

    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)
