"""A corpus of malformed messages played at live vo_node processes over DDS (raw Image and
CompressedImage inputs, side by side): each node stays alive, counts every refusal under its
kind in /diagnostics, goes to WARN while refusing, and tracks the valid frames that follow."""
import re
import subprocess
import time

import cv2
import numpy as np
import pytest

from sginit_ros.data.synthetic import SyntheticSource
from test.ros.conftest import spin_until

pytestmark = pytest.mark.ros
SIZE = (96, 320)
BASE_S = 1000


def _stamp(msg, seconds: float):
    ns = int(round(seconds * 1e9))
    msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000


def _raw(image, seconds, frame_id="cam"):
    from sensor_msgs.msg import Image

    h, w = image.shape[:2]
    msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3)
    msg.data = image.tobytes()
    msg.header.frame_id = frame_id
    _stamp(msg, seconds)
    return msg


def _jpeg(image, seconds, data=None):
    from sensor_msgs.msg import CompressedImage

    msg = CompressedImage(format="rgb8; jpeg compressed bgr8")
    msg.data = data if data is not None else cv2.imencode(".jpg", image[..., ::-1])[1].tobytes()
    msg.header.frame_id = "cam"
    _stamp(msg, seconds)
    return msg


def _info(K, h, w, d=(), model="", seconds=BASE_S):
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo(height=h, width=w, distortion_model=model)
    msg.k = [float(v) for v in np.asarray(K).ravel()]
    msg.d = [float(v) for v in d]
    _stamp(msg, seconds)
    return msg


def _raw_corpus(image, t):
    """(kind it must be counted as, message) for the raw Image node."""
    wrong_encoding = _raw(image, t)
    wrong_encoding.encoding = "yuv422_weird"
    short, trailing, zero, huge, narrow = (_raw(image, t) for _ in range(5))
    short.data = bytes(short.data)[:-10]
    trailing.data = bytes(trailing.data) + b"\x00" * 7
    zero.height, zero.width, zero.step, zero.data = 0, 0, 0, b""
    huge.height = huge.width = 100000
    huge.step = 300000
    narrow.step = 5
    nan_depth = _raw(image, t)
    nan_depth.encoding, nan_depth.step = "32FC1", image.shape[1] * 4
    nan_depth.data = np.full(image.shape[:2], np.nan, np.float32).tobytes()
    return [("malformed_image", m) for m in (wrong_encoding, short, trailing, zero, huge, narrow, nan_depth)]


def _compressed_corpus(image, t):
    full = cv2.imencode(".jpg", image[..., ::-1])[1].tobytes()
    huge_png = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + (100000).to_bytes(4, "big") * 2
                + b"\x08\x02\x00\x00\x00" + bytes(31))  # 60 bytes claiming 100000x100000
    bad = [_jpeg(image, t, b""), _jpeg(image, t, full[:len(full) // 4]), _jpeg(image, t, bytes(range(256))),
           _jpeg(image, t, huge_png)]
    gif = _jpeg(image, t)
    gif.format = "gif"
    return [("malformed_image", m) for m in bad + [gif]]


def _diagnostics(arr, name):
    for st in arr.status:
        if st.name == f"sginit_ros: {name}":
            return st.level, st.message, {kv.key: kv.value for kv in st.values}
    return None


def _start(venv_bin, name, compressed, tmp_path):
    return subprocess.Popen(
        [str(venv_bin / "vo_node"), "--ros-args", "-r", f"__node:={name}", "-p", f"input.image_topic:=/{name}/image",
         "-p", f"input.camera_info_topic:=/{name}/camera_info", "-p", f"input.compressed:={str(compressed).lower()}",
         "-p", f"frontend.image_height:={SIZE[0]}", "-p", f"frontend.image_width:={SIZE[1]}",
         "-p", "frontend.warmup_keyframes:=3", "-p", f"output.trajectory_dir:={tmp_path / name}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_malformed_messages_are_refused_counted_and_valid_frames_tracked_after(ros_context, venv_bin, tmp_path):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from nav_msgs.msg import Odometry
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    frames = list(SyntheticSource("urban", frames=36, seed=12, size=SIZE))
    names = {"vo_raw": False, "vo_jpeg": True}
    procs = {name: _start(venv_bin, name, compressed, tmp_path) for name, compressed in names.items()}
    try:
        node = rclpy.create_node("sginit_fuzz_probe", context=ros_context)
        img_pub = {n: node.create_publisher(CompressedImage if c else Image, f"/{n}/image", qos_profile_sensor_data)
                   for n, c in names.items()}
        info_pub = {n: node.create_publisher(CameraInfo, f"/{n}/camera_info", 10) for n in names}
        diag, odom = {}, {n: [] for n in names}
        levels = {n: set() for n in names}

        def on_diag(arr):
            for n in names:
                got = _diagnostics(arr, n)
                if got is not None:
                    diag[n] = got
                    levels[n].add(got[0])
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
        for n in names:
            node.create_subscription(Odometry, f"/{n}/odometry", odom[n].append, 50)
        counted = lambda n, key: int((diag.get(n) or (0, "", {}))[2].get(key, 0))  # noqa: E731
        make = {"vo_raw": _raw, "vo_jpeg": _jpeg}
        K, (h, w) = frames[0].K, SIZE

        def publish_everywhere(build):
            for n in names:
                msg = build(n)
                if msg is not None:
                    (info_pub if isinstance(msg, CameraInfo) else img_pub)[n].publish(msg)

        def play(messages, until, timeout):
            """Publish the list over and over (best-effort delivery may lose some) until `until()`."""
            end = time.monotonic() + timeout
            k = 0
            while time.monotonic() < end and not until():
                publish_everywhere(lambda n: messages[n][k % len(messages[n])])
                k += 1
                spin_until(node, lambda: False, 0.05)
            return until()

        # 1. images before any camera_info, and camera_infos that cannot be used: counted, nothing tracked
        bad_infos = [_info(K, 0, 0), _info(np.full(9, np.nan), h, w), _info(K, h, w, [0.1, 0, 0, 0, 0], "kannala"),
                     _info(K, h, w, [0.1] * 9, "plumb_bob")]
        phase1 = {n: [make[n](frames[0].image, BASE_S)] + bad_infos for n in names}
        assert play(phase1, lambda: all(counted(n, "malformed_camera_info") >= 4
                                        and counted(n, "waiting_for_camera_info") >= 2 for n in names), 40.0), diag
        assert all(counted(n, "frames") == 0 for n in names)
        # 2. a valid calibration and the first frames of the drive
        publish_everywhere(lambda n: _info(K, h, w))
        t = BASE_S
        for f in frames[:12]:
            t += 0.1
            publish_everywhere(lambda n: make[n](f.image, t))
            spin_until(node, lambda: False, 0.1)
        assert spin_until(node, lambda: all(counted(n, "worker_processed") >= 6 for n in names), 30.0), diag
        # 3. the corpus: broken payloads, and valid images with impossible stamps
        corpus = {"vo_raw": _raw_corpus(frames[11].image, t), "vo_jpeg": _compressed_corpus(frames[11].image, t)}
        for n in names:
            corpus[n] += [("duplicate_stamp", make[n](frames[11].image, t)),
                          ("stamp_zero", make[n](frames[11].image, 0.0)),
                          ("stamp_jump", make[n](frames[11].image, t + 1e6))]
        wanted = {n: {kind: sum(k == kind for k, _ in corpus[n]) for kind, _ in corpus[n]} for n in names}

        def key(kind):
            return kind if kind in ("malformed_image", "stamp_zero") else f"worker_{kind}"
        assert play({n: [m for _, m in corpus[n]] for n in names},
                    lambda: all(counted(n, key(kind)) >= 2 * c for n in names for kind, c in wanted[n].items()),
                    60.0), (diag, wanted)
        assert all(p.poll() is None for p in procs.values()), "a vo_node died on malformed input"
        assert all(DiagnosticStatus.WARN in levels[n] for n in names), levels  # while refusing
        # 4. the drive goes on: tracked, published
        before = {n: len(odom[n]) for n in names}
        for f in frames[12:]:
            t += 0.1
            publish_everywhere(lambda n: make[n](f.image, t))
            spin_until(node, lambda: False, 0.1)
        assert spin_until(node, lambda: all(len(odom[n]) >= before[n] + 12 for n in names), 30.0), \
            {n: len(odom[n]) - before[n] for n in names}
        assert spin_until(node, lambda: all(diag[n][1].startswith("tracking") for n in names), 30.0), diag
        assert all(counted(n, "worker_engine_errors") == 0 and counted(n, "internal_error") == 0 for n in names)
        node.destroy_node()
    finally:
        outs = {}
        for n, p in procs.items():
            p.terminate()
            outs[n] = p.communicate(timeout=20)[0]
    for n, out in outs.items():
        assert "Traceback" not in out and "cv2.error" not in out, out[-3000:]
        assert "skipping malformed image" in out and "skipping camera_info" in out
        assert "repeats the previous frame" in out and "limit input.max_stamp_jump_s" in out
        assert "[ WARN:" not in out  # OpenCV's own lines stay out of the node's output
    # the live defaults: the tracker waits for the mapper, so both take both cores (torch: its default)
    assert re.search(r"engine: init default, \d+ torch thread\(s\), 2 DIS thread\(s\)", outs["vo_raw"])
    assert "engine: motion filter DIS ultrafast (frontend.motion_filter_preset auto)" in outs["vo_raw"]
