"""What vo_node lets through to the engine, and what it refuses, counted by kind.

`InputGate` turns Image / CompressedImage and CameraInfo messages into frames: it decodes
(data/image_codec.py), checks and applies the calibration (data/calibration.py: K, size,
distortion), names the camera frame, and refuses everything else with one rate-limited
warning and a counter per kind. `StampScreen` refuses frames whose stamps cannot be
right (zero, a duplicate, a jump far ahead) before the worker processes them. `health()`
is what /diagnostics reports. No rclpy imports: both are plain Python and testable alone.
"""
from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Callable

from sginit_ros.data.calibration import Calibration, calibration_from_msg
from sginit_ros.data.frame import DataError, Frame
from sginit_ros.data.ros_types import stamp_to_ns
from sginit_ros.ros.convert import image_from_msg

# The camera frame of images whose header.frame_id is empty (and of bag replays), unless
# frames.camera_frame names one.
DEFAULT_CAMERA_FRAME = "camera_optical_frame"
WARN_PERIOD_S = 5.0  # a kind's warnings after its first: at most one per period, with the count
SILENCE_ERROR_S = 5.0  # no valid frame for this long: /diagnostics level ERROR
REJECTING_WARN_S = 5.0  # a rejection within this long: /diagnostics level WARN

# counter -> what it counts; each is a /diagnostics value. The gate's (messages):
GATE_REJECTIONS = {
    "waiting_for_camera_info": "images before the first valid camera_info",
    "malformed_image": "images that could not be decoded (encoding, size, data)",
    "malformed_camera_info": "camera_info messages refused (K, size, distortion)",
    "stamp_zero": "images stamped 0 (a driver that sets no stamp)",
    "internal_error": "messages whose handling raised an unexpected error",
}
# and the stamp screen's (frames, in the worker; a replayed bag's too):
STAMP_REJECTIONS = {
    "duplicate_stamp": "frames with the stamp of the previous frame",
    "stamp_jump": "frames stamped more than input.max_stamp_jump_s after the previous one",
}


class RateLimitedWarnings:
    """The first warning of each kind and reason, then at most one per WARN_PERIOD_S for that
    reason, saying how many of the kind so far (a flood of bad messages is no flood of lines)."""

    def __init__(self, warn: Callable[[str], None], clock: Callable[[], float] = time.monotonic):
        self._warn, self._clock = warn, clock
        self._last: dict[tuple[str, str], float] = {}

    def __call__(self, kind: str, count: int, text: str) -> None:
        key = (kind, _DIGITS.sub("#", text))  # (the reason, whatever its numbers)
        now = self._clock()
        last = self._last.get(key)
        if last is None or now - last >= WARN_PERIOD_S:
            if len(self._last) > 1000:  # (bounded, whatever arrives)
                self._last.clear()
            self._last[key] = now
            self._warn(f"{text} ({count} {kind.replace('_', ' ')} so far)")


_DIGITS = re.compile(r"\d+")


@dataclass
class Health:
    level: str  # "OK" | "WARN" | "ERROR"
    message: str


class InputGate:
    """Messages in, frames (or None, counted) out. Not thread-safe: the executor's callbacks."""

    def __init__(self, camera_frame: str, warn: Callable[[str], None], clock: Callable[[], float] = time.monotonic):
        self.camera_frame = camera_frame  # frames.camera_frame ("" = the image's frame_id)
        self.clock = clock
        self.calibration: Calibration | None = None
        self.counts = {"images": 0, "frames": 0, **{kind: 0 for kind in GATE_REJECTIONS}}
        self._warn = RateLimitedWarnings(warn, clock)
        self._started = clock()
        self.last_rejection: float | None = None

    def reject(self, kind: str, text: str) -> None:
        self.counts[kind] += 1
        self.last_rejection = self.clock()
        self._warn(kind, self.counts[kind], text)

    def on_camera_info(self, msg) -> None:
        try:
            calibration = calibration_from_msg(msg)
        except DataError as exc:
            self.reject("malformed_camera_info", f"skipping camera_info: {exc}")
            return
        if self.calibration is None or not _same_calibration(self.calibration, calibration):
            self.calibration = calibration  # (a new one: its remap tables are built on first use)

    def on_image(self, msg, image_topic: str, camera_info_topic: str) -> tuple[Frame, str] | None:
        """The frame and its camera frame_id, or None (counted and warned about)."""
        self.counts["images"] += 1
        if self.calibration is None:
            self.reject("waiting_for_camera_info",
                        f"no valid camera_info yet on {camera_info_topic}; dropping images from {image_topic}")
            return None
        stamp = stamp_to_ns(msg.header.stamp)
        if stamp <= 0:
            self.reject("stamp_zero", "skipping an image stamped 0: its driver sets no header.stamp")
            return None
        try:
            image = image_from_msg(msg)
        except DataError as exc:
            self.reject("malformed_image", f"skipping malformed image: {exc}")
            return None
        calibration = self.calibration
        frame = Frame(calibration.undistort(image), stamp, calibration.K_at(image.shape[:2]), self.counts["frames"])
        self.counts["frames"] += 1
        return frame, self.camera_frame or msg.header.frame_id or DEFAULT_CAMERA_FRAME

    def health(self, tracking_status: str, live: bool, last_valid: float | None,
               last_refusal: float | None = None, refusing: tuple[str, ...] = ()) -> Health:
        """/diagnostics: ERROR when no valid frame came for SILENCE_ERROR_S (live only), WARN while
        inputs are being refused or the tracker is lost, else OK. last_valid: clock() of the newest
        frame the worker accepted; last_refusal, refusing: the worker's newest refusal and the kinds
        it has refused."""
        now = self.clock()
        if live:
            since = now - (last_valid if last_valid is not None else self._started)
            if since > SILENCE_ERROR_S:
                what = "no camera_info" if self.calibration is None else "no valid image"
                return Health("ERROR", f"{what} for {since:.0f} s")
        newest = max((t for t in (self.last_rejection, last_refusal) if t is not None), default=None)
        if newest is not None and now - newest < REJECTING_WARN_S:
            kinds = [k for k in GATE_REJECTIONS if self.counts[k]] + list(refusing)
            return Health("WARN", f"{tracking_status}; refusing inputs ({', '.join(kinds)})")
        if tracking_status == "lost":
            return Health("WARN", "tracking lost")
        return Health("OK", tracking_status)


def _same_calibration(a: Calibration, b: Calibration) -> bool:
    return a.size == b.size and a.model == b.model and a.D == b.D and bool((a.K == b.K).all())


class StampScreen:
    """Refuses a frame with the previous frame's stamp, and one more than max_jump_s after it; a
    jump is accepted when the frame after it continues from it (a real gap: the caller resets the
    tracker). Backwards stamps are the caller's (a reset)."""

    def __init__(self, max_jump_s: float):
        self.max_jump_ns = int(max_jump_s * 1e9) if max_jump_s > 0 else None
        self.last: int | None = None  # the newest accepted stamp
        self._jumped: int | None = None  # a refused stamp far ahead, in case the stream goes on from it

    def screen(self, stamp: int) -> tuple[str | None, str | None]:
        """(refusal kind, why) to drop the frame, or (None, why the tracker must reset, or None)."""
        if self.last is None or stamp < self.last:
            self.last, self._jumped = stamp, None
            return None, None
        if stamp == self.last:
            return "duplicate_stamp", f"stamp {stamp} ns repeats the previous frame's"
        gap = stamp - self.last
        if self.max_jump_ns is None or gap <= self.max_jump_ns:
            self.last, self._jumped = stamp, None
            return None, None
        if self._jumped is not None and 0 < stamp - self._jumped <= self.max_jump_ns:
            self.last, self._jumped = stamp, None  # the stream goes on after the gap
            return None, f"stamps jumped ahead by {gap / 1e9:.1f} s"
        self._jumped = stamp
        return "stamp_jump", f"stamp {gap / 1e9:.3f} s after the previous frame (limit input.max_stamp_jump_s)"

    def reset(self) -> None:
        self.last, self._jumped = None, None
