"""vo_node end to end over real DDS: a camera process streams a synthetic drive
at 10 Hz, vo_node runs in its own process, this process subscribes and calls
the services; and offline replay against `sginit run`."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sginit_ros.data.kitti import KittiOdometry
from sginit_ros.data.ros_types import stamp_to_ns
from sginit_ros.data.kitti_writer import write_synthetic_kitti
from test.ros.conftest import spin_until

pytestmark = pytest.mark.ros
HELPERS = Path(__file__).parent / "helpers"
SIZE_PARAMS = ["-p", "frontend.image_height:=96", "-p", "frontend.image_width:=320"]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("drive")
    write_synthetic_kitti(root, dict(preset="urban", frames=40, seed=31, size=(96, 320)), workers=1)
    return root


@pytest.fixture(scope="module")
def drive_bag(drive, tmp_path_factory, venv_bin):
    bag = tmp_path_factory.mktemp("bag") / "drive"
    subprocess.run([str(venv_bin / "sginit"), "kitti2bag", "--root", str(drive), "--out", str(bag)], check=True,
                   capture_output=True)
    return bag


def test_live_stream_outputs_and_services(ros_context, venv_bin, drive, tmp_path):
    import rclpy
    from nav_msgs.msg import Odometry, Path as PathMsg
    from sensor_msgs.msg import Image
    from std_srvs.srv import Trigger

    sys.path.insert(0, str(HELPERS))
    from stream_frames import STAMP_BASE_NS

    node_proc = subprocess.Popen([str(venv_bin / "vo_node"), "--ros-args", *SIZE_PARAMS,
                                  "-p", f"output.trajectory_dir:={tmp_path / 'traj'}", "-p", "input.queue_size:=8",
                                  # a 40-frame live stream loses frames under load: a short warm-up
                                  # keeps "tracking" reachable (8 keyframes failed once in a full run)
                                  "-p", "frontend.warmup_keyframes:=4"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    cam = None
    try:
        node = rclpy.create_node("sginit_output_probe", context=ros_context)
        got = {"odom": [], "path": [], "depth": [], "diag": []}
        from diagnostic_msgs.msg import DiagnosticArray

        def on_diag(arr):
            for st in arr.status:
                if st.name.startswith("sginit_ros"):
                    got["diag"].append({kv.key: float(kv.value) for kv in st.values})
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        node.create_subscription(Odometry, "/vo_node/odometry", got["odom"].append, 50)
        node.create_subscription(PathMsg, "/vo_node/path", got["path"].append, 10)
        node.create_subscription(Image, "/vo_node/keyframe_depth", got["depth"].append, 10)
        save = node.create_client(Trigger, "/vo_node/save_trajectory")
        reset = node.create_client(Trigger, "/vo_node/reset")
        assert spin_until(node, lambda: save.service_is_ready() and reset.service_is_ready(), 30.0)
        cam = subprocess.Popen([sys.executable, str(HELPERS / "stream_frames.py"), "--root", str(drive)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert spin_until(node, lambda: len(got["odom"]) >= 20, 60.0), f"odometry: {len(got['odom'])}"
        # save while streaming
        fut = save.call_async(Trigger.Request())
        assert spin_until(node, fut.done, 40.0)
        assert fut.result().success, fut.result().message
        files = fut.result().message.split()
        assert any(f.endswith("_tum.txt") for f in files) and all(Path(f).is_file() for f in files)
        assert len(np.loadtxt(files[0], ndmin=2)) >= 20
        assert spin_until(node, lambda: cam.poll() is not None, 30.0)
        # live mode may drop frames when the engine falls behind; wait until the queue is empty
        seen = {"n": -1, "since": 0.0}

        def settled():
            import time
            if len(got["odom"]) != seen["n"]:
                seen.update(n=len(got["odom"]), since=time.monotonic())
            return time.monotonic() - seen["since"] > 3.0

        spin_until(node, settled, 30.0)
        assert len(got["odom"]) >= 20, f"odometry: {len(got['odom'])}"
        # every image the node received is accounted for, once the queue is empty: published,
        # dropped, or waited on camera_info
        def accounted():
            d = got["diag"][-1] if got["diag"] else {}
            return bool(d) and d["queued"] == 0 and d["odometry_published"] == len(got["odom"]) and \
                d["images"] == d["odometry_published"] + d["queue_drops"] + d["waiting_for_camera_info"]

        assert spin_until(node, accounted, 60.0), got["diag"][-1] if got["diag"] else "no diagnostics"
        d = got["diag"][-1]
        assert d["images"] >= 20 and d["malformed_image"] == 0  # best-effort QoS may lose a few under load
        assert 0 <= d["mapper_backlog"] <= d["keyframes"]
        n_before = len(got["odom"])

        source = KittiOdometry(drive)
        stamps = {STAMP_BASE_NS + int(s): i for i, s in enumerate(source.stamps_ns)}
        odom = got["odom"]
        idx = [stamps.get(stamp_to_ns(m.header.stamp)) for m in odom]
        assert None not in idx, "odometry stamps must be the input image stamps"
        assert idx == sorted(idx) and len(set(idx)) == len(idx)
        assert {m.header.frame_id for m in odom} == {"odom"} and {m.child_frame_id for m in odom} == {"cam_optical"}
        tracking = [m for m in odom if m.pose.covariance[0] < 1.0]
        assert tracking, "no frame reported as tracking"
        from sginit_ros.eval.trajectory_metrics import trajectory_errors
        from sginit_ros.data.trajectory_io import tum_rows_to_matrices

        est = tum_rows_to_matrices(np.array([[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z,
                                              m.pose.pose.orientation.x, m.pose.pose.orientation.y,
                                              m.pose.pose.orientation.z, m.pose.pose.orientation.w] for m in odom]))
        err = trajectory_errors(source.gt_poses[idx], est)
        # online (not yet refined) poses of a live run with drops; a frame-convention slip scores ~100%
        assert err["ate_sim3"] < 0.25 * err["path_length_m"], err
        assert got["path"] and got["path"][-1].header.frame_id == "odom" and len(got["path"][-1].poses) >= 3
        d = got["depth"][-1]
        assert d.encoding == "32FC1" and d.header.frame_id == "cam_optical" and (d.height, d.width) == (12, 40)
        depth = np.frombuffer(bytes(d.data), dtype=np.float32)
        assert np.isfinite(depth).mean() > 0.5 and np.nanmin(depth) > 0

        fut = reset.call_async(Trigger.Request())
        assert spin_until(node, fut.done, 40.0) and fut.result().success
        assert len(got["odom"]) == n_before
        # the same drive again after the reset: tracking starts over at the identity
        cam = subprocess.Popen([sys.executable, str(HELPERS / "stream_frames.py"), "--root", str(drive),
                                "--start-delay", "0.5"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert spin_until(node, lambda: len(got["odom"]) > n_before + 5, 30.0)
        first = got["odom"][n_before].pose.pose.position
        assert abs(first.x) + abs(first.y) + abs(first.z) < 1e-9
        assert node_proc.poll() is None
    finally:
        if cam is not None and cam.poll() is None:
            cam.kill()
        node_proc.send_signal(2)
        out, _ = node_proc.communicate(timeout=60)
    assert node_proc.returncode == 0, out[-3000:]
    assert "trajectory written" in out  # flushed on SIGINT


def test_replay_reproduces_sginit_run_and_records_outputs(venv_bin, drive_bag, tmp_path):
    run_out = tmp_path / "run"
    subprocess.run([str(venv_bin / "sginit"), "run", "--input", str(drive_bag), "--out", str(run_out),
                    "--size", "96x320", "--no-global-ba"], check=True, capture_output=True)  # (vo_node's default)
    rec = tmp_path / "outputs_bag"
    proc = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", *SIZE_PARAMS, "-p", f"replay_bag:={drive_bag}",
                           "-p", f"record_out:={rec}", "-p", f"output.trajectory_dir:={tmp_path / 'traj'}"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    tum = sorted((tmp_path / "traj").glob("trajectory-*/trajectory_tum.txt"))
    assert (tmp_path / "traj" / "latest" / "trajectory_tum.txt").is_file()  # results.py's rule
    assert len(tum) == 1
    ours, theirs = np.loadtxt(tum[0]), np.loadtxt(run_out / "trajectory_tum.txt")
    assert ours.shape == theirs.shape == (40, 8)
    assert np.allclose(ours, theirs, atol=1e-9)

    from rosbags.highlevel import AnyReader

    with AnyReader([rec]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        odoms = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(
            connections=[c for c in reader.connections if c.topic == "/vo_node/odometry"])]
    keyframes = int(json.loads((run_out / "timing.json").read_text())["frames"])
    assert counts["/vo_node/odometry"] == 40 and keyframes == 40
    assert counts["/ground_truth/odom"] == 40
    assert counts["/vo_node/path"] == counts["/vo_node/keyframe_depth"] >= 3
    assert types["/vo_node/keyframe_depth"] == "sensor_msgs/msg/Image"
    stamps = [o.header.stamp.sec * 10**9 + o.header.stamp.nanosec for o in odoms]
    assert np.allclose(np.array(stamps) * 1e-9, theirs[:, 0], atol=1e-6)  # bag stamps, not wall time
    # an existing record_out is never overwritten
    again = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", "-p", f"replay_bag:={drive_bag}",
                            "-p", f"record_out:={rec}"], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already exists" in again.stderr


def test_replay_of_a_corrupt_bag_is_one_clear_error(venv_bin, tmp_path):
    bag = tmp_path / "broken"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9, storage_identifier: mcap}\n")
    proc = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", "-p", f"replay_bag:={bag}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "vo_node: error:" in proc.stderr and "Traceback" not in proc.stderr


def test_with_the_final_global_ba_the_node_writes_the_refined_trajectory(venv_bin, drive_bag, tmp_path, capsys):
    """frontend.final_global_ba: the trajectory vo_node writes at shutdown is refined as `sginit run
    --global-ba` refines it (keeping only what the global BA can reach), and scale.camera_height_m
    reaches the road-plane scale as `sginit run --camera-height` does (this small drive shows no
    plane: test_refined_trajectory_in_metres checks the scale itself)."""
    from sginit_ros.cli import main

    capsys.readouterr()
    assert main(["run", "--input", str(drive_bag), "--out", str(tmp_path / "run"), "--size", "96x320",
                 "--global-ba", "full", "--camera-height", "1.65"]) == 0
    assert "metric_scale" in json.loads(capsys.readouterr().out)
    proc = subprocess.run([str(venv_bin / "vo_node"), "--ros-args", *SIZE_PARAMS, "-p", f"replay_bag:={drive_bag}",
                           "-p", "frontend.final_global_ba:=true", "-p", f"output.trajectory_dir:={tmp_path / 'traj'}",
                           "-p", "scale.camera_height_m:=1.65"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "metric scale" in proc.stderr + proc.stdout
    ours = np.loadtxt(tmp_path / "traj" / "latest" / "trajectory_tum.txt")
    refined = np.loadtxt(tmp_path / "run" / "trajectory_tum.txt")
    assert np.allclose(ours, refined, atol=1e-9)
