"""Building the engine (sginit_ros/engine.py)."""
import subprocess
import sys

KERNELS = ("relative_poses", "edge_costs", "linearize_maps", "assemble_pose_system", "schur_complement",
           "back_substitute")


def test_building_an_engine_loads_the_ba_kernels_before_the_first_frame():
    """numba loads a kernel from its cache at its first call (0.25 s for the BA core): build_vo does
    it, so that it does not land in the warm-up's optimisation. A fresh process: here they are loaded."""
    code = ("from sginit_ros.backend import ba_kernels as k\n"
            "from sginit_ros.config import SginitConfig\n"
            "from sginit_ros.engine import build_vo\n"
            f"loaded = lambda: all(getattr(k, name).signatures for name in {KERNELS!r})\n"
            "before = loaded()\n"
            "build_vo(SginitConfig())\n"
            "print(before, loaded())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["False", "True"]
