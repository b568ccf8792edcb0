"""The OpenMP spin setting: set for the engine's commands before torch loads, never over the user's."""
import os
import subprocess
import sys

PROBE = """
import os, sys, tempfile
from sginit_ros.cli import main
assert "torch" not in sys.modules  # (the CLI loads torch only in a command)
rc = main(["run", "--input", os.path.join(tempfile.mkdtemp(), "missing"), "--out", tempfile.mkdtemp()])
from sginit_ros.openmp import limit_spinning
print(rc, os.environ.get("GOMP_SPINCOUNT"), "torch" in sys.modules)
import torch
print(limit_spinning())
"""


def _probe(env_extra: dict) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "GOMP_SPINCOUNT"}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_engine_commands_limit_spinning_before_torch_loads():
    from sginit_ros.openmp import ENGINE_SPIN_COUNT

    rc, spin, torch_loaded, after_torch = _probe({})
    assert rc == "2"  # (the missing input: a clear error, after the setting)
    assert spin == ENGINE_SPIN_COUNT and torch_loaded == "False"
    assert after_torch == "False"  # too late once torch has loaded: said, not pretended


def test_a_users_spin_count_wins():
    assert _probe({"GOMP_SPINCOUNT": "77"})[1] == "77"
