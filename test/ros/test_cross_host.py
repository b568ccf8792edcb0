"""vo_node in one network namespace, a viewer in another, joined by a veth pair
the test creates and removes: DDS discovery and data cross a real link."""
import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from sginit_ros.data.kitti_writer import write_synthetic_kitti

pytestmark = pytest.mark.ros
HELPERS = Path(__file__).parent / "helpers"


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None:
        pytest.skip("iproute2 (ip) is not installed")
    tag = uuid.uuid4().hex[:6]
    a, b = f"sgA{tag}", f"sgB{tag}"
    probe = _ip("netns", "add", a, check=False)
    if probe.returncode != 0:
        pytest.skip(f"cannot create network namespaces here: {probe.stderr.strip()}")
    try:
        _ip("netns", "add", b)
        _ip("link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        for ns, dev, addr in ((a, f"va{tag}", "10.77.0.1/24"), (b, f"vb{tag}", "10.77.0.2/24")):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", addr, "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up", "multicast", "on")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # DDS discovery multicast
        yield a, b
    finally:
        for ns in (a, b):
            _ip("netns", "del", ns, check=False)


def test_viewer_in_another_namespace_receives_odometry(two_hosts, tmp_path, venv_bin):
    ns_a, ns_b = two_hosts
    drive = tmp_path / "drive"
    write_synthetic_kitti(drive, dict(preset="urban", frames=30, seed=32, size=(96, 320)), workers=1)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET")  # this test's own link, not localhost
    netns = ["ip", "netns", "exec"]
    viewer = subprocess.Popen([*netns, ns_b, sys.executable, str(HELPERS / "count_odometry.py"),
                               "/vo_node/odometry", "40", "15"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    node = subprocess.Popen([*netns, ns_a, str(venv_bin / "vo_node"), "--ros-args", "-p",
                             "frontend.image_height:=96", "-p", "frontend.image_width:=320",
                             "-p", f"output.trajectory_dir:={tmp_path / 'traj'}"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    cam = subprocess.Popen([*netns, ns_a, sys.executable, str(HELPERS / "stream_frames.py"), "--root", str(drive),
                            "--start-delay", "4"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, err = viewer.communicate(timeout=60)
        assert viewer.returncode == 0, err[-2000:]
        result = json.loads(out.strip().splitlines()[-1])
        assert result["count"] >= 10, result
        assert result["child_frame_id"] == "cam_optical"
    finally:
        for p in (cam, node, viewer):
            if p.poll() is None:
                p.terminate()
        for p in (cam, node, viewer):
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
