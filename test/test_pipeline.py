"""pipeline.py helpers shared by `sginit run` and vo_node."""
import pytest
import torch

from sginit_ros.config import from_flat
from sginit_ros.pipeline import set_engine_threads


@pytest.fixture
def keep_threads():
    n = torch.get_num_threads()
    yield n
    torch.set_num_threads(n)


def test_engine_threads_auto_and_explicit(keep_threads):
    set_engine_threads(from_flat({}), auto=0)  # batch runs: torch's default is left alone
    assert torch.get_num_threads() == keep_threads
    set_engine_threads(from_flat({}), auto=1)  # vo_node's automatic choice
    assert torch.get_num_threads() == 1
    set_engine_threads(from_flat({"engine_threads": 2}), auto=1)  # the user's value wins
    assert torch.get_num_threads() == 2
