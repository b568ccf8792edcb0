"""colcon builds the package as ament_python, laid out the way `ros2 run` resolves it."""
import os
import shutil
import subprocess
import sys

import pytest

from test.conftest import REPO

PACKAGE_FILES = ["package.xml", "setup.py", "setup.cfg", "resource", "config", "launch", "sginit_ros"]


@pytest.mark.slow
def test_colcon_build_installs_ros2_run_layout(tmp_path, venv_bin):
    colcon = venv_bin / "colcon"
    if not colcon.exists():
        pytest.fail(f"colcon is not installed next to {sys.executable} (requirements-test.txt)")
    src = tmp_path / "ws" / "src" / "sginit_ros"
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(path, src / name)
    ws = tmp_path / "ws"
    env = dict(os.environ, PATH=f"{venv_bin}:{os.environ['PATH']}")
    build = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws, env=env,
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout + build.stderr

    install = ws / "install"
    # The ament index marker is how `ros2 run` / ament_index find the package.
    assert (install / "sginit_ros" / "share" / "ament_index" / "resource_index" / "packages" / "sginit_ros").is_file()
    share = install / "sginit_ros" / "share" / "sginit_ros"
    assert (share / "config" / "params.yaml").is_file()
    assert (share / "config" / "vo.rviz").is_file() and (share / "launch" / "vo.launch.py").is_file()
    assert (share / "launch" / "vo.launch.py").is_file()
    assert (share / "package.xml").is_file()

    exe = install / "sginit_ros" / "lib" / "sginit_ros" / "vo_node"
    assert exe.is_file() and os.access(exe, os.X_OK)
    site = next((install / "sginit_ros" / "lib").glob("python3*/site-packages"))
    run_env = dict(env, PYTHONPATH=f"{site}:{env.get('PYTHONPATH', '')}")
    out = subprocess.run([str(exe), "--help"], env=run_env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "vo_node" in out.stdout and "input.image_topic" in out.stdout
