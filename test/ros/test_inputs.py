"""The node's input gate and stamp screen, with real sensor_msgs messages and no DDS:
each refusal is counted under its kind, warned about without flooding, and never raises."""
import numpy as np
import pytest

from sginit_ros.data.calibration import parse_calibration
from sginit_ros.ros.inputs import (DEFAULT_CAMERA_FRAME, GATE_REJECTIONS, SILENCE_ERROR_S, WARN_PERIOD_S, InputGate,
                                   RateLimitedWarnings, StampScreen)

K = [50.0, 0.0, 32.0, 0.0, 50.0, 24.0, 0.0, 0.0, 1.0]


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _info(h=48, w=64, k=K, d=(), model=""):
    from sensor_msgs.msg import CameraInfo

    msg = CameraInfo(height=h, width=w, distortion_model=model)
    msg.k = list(k)
    msg.d = list(d)
    return msg


def _image(stamp_s=1, frame_id="cam", h=48, w=64):
    from sensor_msgs.msg import Image

    msg = Image(height=h, width=w, encoding="mono8", is_bigendian=0, step=w)
    msg.data = np.arange(h * w, dtype=np.uint8).tobytes()
    msg.header.stamp.sec = stamp_s
    msg.header.frame_id = frame_id
    return msg


def _compressed(data: bytes, fmt="jpeg"):
    from sensor_msgs.msg import CompressedImage

    msg = CompressedImage(format=fmt)
    msg.data = data
    msg.header.stamp.sec = 1
    return msg


def test_the_gate_counts_each_refusal_by_kind_and_lets_valid_frames_through():
    lines, clock = [], Clock()
    gate = InputGate("", lines.append, clock)
    assert gate.on_image(_image(), "/img", "/info") is None
    assert gate.counts["waiting_for_camera_info"] == 1 and "no valid camera_info yet on /info" in lines[-1]
    for bad in (_info(h=0, w=0), _info(k=[float("nan")] * 9), _info(d=[0.1, 0, 0, 0, 0], model="kannala"),
                _info(d=[0.1, 0, 0, 0, 0, 0, 0, 0, 0.5], model="plumb_bob")):
        gate.on_camera_info(bad)
    assert gate.counts["malformed_camera_info"] == 4 and gate.calibration is None
    gate.on_camera_info(_info())
    frame, frame_id = gate.on_image(_image(frame_id=""), "/img", "/info")
    assert frame_id == DEFAULT_CAMERA_FRAME and frame.stamp_ns == 1_000_000_000 and frame.image.shape == (48, 64)
    assert gate.on_image(_image(frame_id="cam"), "/img", "/info")[1] == "cam"
    assert gate.on_image(_image(stamp_s=0), "/img", "/info") is None and gate.counts["stamp_zero"] == 1
    fixed = InputGate("fixed_frame", lines.append)
    fixed.on_camera_info(_info())
    assert fixed.on_image(_image(frame_id="cam"), "/img", "/info")[1] == "fixed_frame"
    short, trailing, huge = _image(), _image(), _image()
    short.data = bytes(short.data)[:-1]
    trailing.data = bytes(trailing.data) + b"\x00"
    huge.height = huge.width = huge.step = 100000  # (the data stays small)
    corpus = [short, trailing, huge, _compressed(b""), _compressed(b"\xff\xd8\xff\xe0 garbage"),
              _compressed(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x01\x86\xa0\x00\x01\x86\xa0\x08\x00\x00\x00\x00"),
              _compressed(b"gif!", fmt="gif")]
    for msg in corpus:
        assert gate.on_image(msg, "/img", "/info") is None
    assert gate.counts["malformed_image"] == len(corpus) and gate.counts["frames"] == 2
    assert gate.counts["internal_error"] == 0 and set(GATE_REJECTIONS) <= set(gate.counts)


def test_undistortion_is_applied_with_the_calibration_and_refitted_to_binning():
    gate = InputGate("", lambda _: None)
    gate.on_camera_info(_info(h=96, w=128, k=[100.0, 0, 64, 0, 100.0, 48, 0, 0, 1], d=[-0.2, 0.05, 0, 0, 0],
                              model="plumb_bob"))
    frame, _ = gate.on_image(_image(), "/img", "/info")  # a 2x2-binned image of that camera
    expected = parse_calibration([100.0, 0, 64, 0, 100.0, 48, 0, 0, 1], [-0.2, 0.05, 0, 0, 0], "plumb_bob", 96, 128)
    raw = np.frombuffer(_image().data, np.uint8).reshape(48, 64)
    assert np.array_equal(frame.image, expected.undistort(raw)) and not np.array_equal(frame.image, raw)
    assert np.allclose(frame.K, expected.K_at((48, 64)))


def test_health_goes_to_warn_while_refusing_and_to_error_when_nothing_valid_arrives():
    clock = Clock()
    gate = InputGate("", lambda _: None, clock)
    assert gate.health("tracking", True, last_valid=clock.t).level == "OK"
    gate.on_camera_info(_info(h=0, w=0))
    assert gate.health("tracking", True, last_valid=clock.t).level == "WARN"
    clock.t += 4
    assert gate.health("lost", True, last_valid=clock.t).level == "WARN"
    clock.t += 2
    ok = gate.health("tracking", True, last_valid=clock.t)
    assert ok.level == "OK", ok
    assert gate.health("tracking", True, last_valid=clock.t, last_refusal=clock.t - 1,
                       refusing=("duplicate_stamp",)).message.endswith("(malformed_camera_info, duplicate_stamp)")
    silent = gate.health("tracking", True, last_valid=clock.t - SILENCE_ERROR_S - 1)
    assert silent.level == "ERROR" and "no camera_info" in silent.message
    assert gate.health("tracking", False, last_valid=None).level == "OK"  # (a replay is never "silent")


def test_warnings_are_rate_limited_per_reason():
    lines, clock = [], Clock()
    warn = RateLimitedWarnings(lines.append, clock)
    for n in range(50):
        warn("malformed_image", n + 1, f"image data has {n} bytes")
    warn("malformed_image", 51, "unsupported image encoding 'yuv'")
    assert len(lines) == 2 and "(1 malformed image so far)" in lines[0]
    clock.t += WARN_PERIOD_S
    warn("malformed_image", 52, "image data has 7 bytes")
    assert len(lines) == 3 and "(52 malformed image so far)" in lines[-1]


@pytest.mark.parametrize("max_jump_s", [10.0, 0.0])
def test_the_stamp_screen_refuses_duplicate_and_far_ahead_stamps(max_jump_s):
    screen = StampScreen(max_jump_s)
    s = 1_000_000_000
    assert screen.screen(0) == (None, None)  # (an offline source's first frame; live ones: the gate)
    assert screen.screen(5 * s) == (None, None)
    assert screen.screen(5 * s)[0] == "duplicate_stamp"
    assert screen.screen(int(5.1 * s)) == (None, None)
    future = screen.screen(int(1e6 * s))
    if max_jump_s == 0:  # no limit
        assert future == (None, None)
        return
    assert future[0] == "stamp_jump"
    assert screen.screen(int(5.2 * s)) == (None, None)  # the outlier is forgotten, the stream goes on
    assert screen.screen(int(100 * s))[0] == "stamp_jump"  # a real gap: refused once,
    kind, reset = screen.screen(int(100.1 * s))  # then accepted when the stream continues from it
    assert kind is None and "jumped ahead by 94.9 s" in reset
    assert screen.screen(int(50 * s)) == (None, None)  # backwards: the worker resets
