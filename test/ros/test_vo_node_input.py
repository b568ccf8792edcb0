"""vo_node in its own process: camera_info gating and diagnostics over DDS."""
import subprocess

import numpy as np
import pytest

from test.ros.conftest import spin_until

pytestmark = pytest.mark.ros


def _image_msg(node, h=48, w=64, encoding="mono8"):
    from sensor_msgs.msg import Image

    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=0)
    ch = 3 if encoding in ("rgb8", "bgr8") else 1
    msg.step = w * ch
    msg.data = np.random.default_rng(0).integers(0, 255, h * w * ch, dtype=np.uint8).tobytes()
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.header.frame_id = "camera_optical_frame"
    return msg


def _diag_values(arr):
    for st in arr.status:
        if st.name.startswith("sginit_ros"):
            return {kv.key: float(kv.value) for kv in st.values}
    return None


def test_images_wait_for_camera_info_and_malformed_are_counted(ros_context, venv_bin, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    proc = subprocess.Popen([str(venv_bin / "vo_node"), "--ros-args", "-p", "input.image_topic:=/t/image",
                             "-p", "input.camera_info_topic:=/t/camera_info",
                             "-p", f"output.trajectory_dir:={tmp_path}"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        node = rclpy.create_node("sginit_camera_probe", context=ros_context)
        img_pub = node.create_publisher(Image, "/t/image", qos_profile_sensor_data)
        info_pub = node.create_publisher(CameraInfo, "/t/camera_info", 10)
        latest = {}
        node.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: latest.update(v=_diag_values(m) or latest.get("v")), 10)
        # Phase 1: images without camera_info are counted and dropped.
        timer = node.create_timer(0.1, lambda: img_pub.publish(_image_msg(node)))
        assert spin_until(node, lambda: (latest.get("v") or {}).get("waiting_for_camera_info", 0) >= 3, 40.0)
        assert latest["v"]["frames"] == 0
        # Phase 2: with camera_info, frames flow; a malformed image is skipped and counted.
        info = CameraInfo(height=48, width=64)
        info.k = [50.0, 0.0, 32.0, 0.0, 50.0, 24.0, 0.0, 0.0, 1.0]
        info_timer = node.create_timer(0.2, lambda: info_pub.publish(info))
        assert spin_until(node, lambda: (latest.get("v") or {}).get("frames", 0) >= 3, 30.0)
        node.destroy_timer(timer)
        wrong_encoding = _image_msg(node)
        wrong_encoding.encoding = "yuv422_weird"
        short = _image_msg(node)
        short.data = short.data[:-10]  # wrong data length
        empty = _image_msg(node)
        empty.height, empty.width, empty.step, empty.data = 0, 0, 0, b""  # zero size
        bad = iter([wrong_encoding, short, empty] * 100)
        timer = node.create_timer(0.1, lambda: img_pub.publish(next(bad)))
        # best-effort (SensorData) delivery may lose a few: wait for each kind several times over
        assert spin_until(node, lambda: latest["v"].get("malformed", 0) >= 15, 40.0)
        assert proc.poll() is None, "vo_node died on malformed input"
        node.destroy_timer(timer)
        node.destroy_timer(info_timer)
        node.destroy_node()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert "engine: init default, 1 torch thread(s), 1 DIS thread(s)" in out  # the live defaults
    assert "engine: motion filter DIS ultrafast (frontend.motion_filter_preset auto)" in out
    assert "no camera_info yet on /t/camera_info" in out
    assert "skipping malformed image" in out
    warnings = [line for line in out.splitlines() if "skipping malformed image" in line]
    for reason in ("yuv422_weird", "image data has", "zero size"):
        assert any(reason in line for line in warnings), (reason, warnings[-6:])
