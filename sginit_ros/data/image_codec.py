"""Image payloads <-> numpy: sensor_msgs/Image and CompressedImage (shared by the bag
reader and the ROS node; both message flavours have the same field names) and image
files. Every decode refuses sizes over MAX_IMAGE_PIXELS before it allocates and turns
OpenCV's errors into one DataError."""
from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from sginit_ros.data.frame import DataError

# The largest image any decoder accepts (50 MP: an 8K frame is 33 MP). A header claiming more
# is refused before OpenCV allocates for it.
MAX_IMAGE_PIXELS = 50_000_000

# Decoding failures are reported as DataError; OpenCV's own warning lines would reach stderr
# outside the caller's logger.
cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

# encoding -> (channels, dtype)
ENCODINGS = {
    "mono8": (1, np.uint8), "8UC1": (1, np.uint8),
    "rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "8UC3": (3, np.uint8),
    "rgba8": (4, np.uint8), "bgra8": (4, np.uint8),
    "mono16": (1, np.uint16), "16UC1": (1, np.uint16),
}


def _as_bytes(data) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).ravel()
    return np.frombuffer(memoryview(data), dtype=np.uint8)


def decode_image(height: int, width: int, encoding: str, is_bigendian: int, step: int, data) -> np.ndarray:
    """uint8 HxW (mono) or HxWx3 (RGB) from a raw Image message's fields."""
    if encoding not in ENCODINGS:
        raise DataError(f"unsupported image encoding {encoding!r} (supported: {', '.join(ENCODINGS)})")
    if height <= 0 or width <= 0:
        raise DataError(f"image has zero size ({width}x{height})")
    _check_pixels(height, width, "image")
    channels, dtype = ENCODINGS[encoding]
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise DataError(f"image step {step} is smaller than width x pixel size ({row_bytes})")
    buf = _as_bytes(data)
    if buf.size != step * height:  # (short: truncated; long: the fields do not describe the data)
        raise DataError(f"image data has {buf.size} bytes, expected step x height = {step * height}")
    rows = buf[: step * height].reshape(height, step)[:, :row_bytes]
    order = ">" if is_bigendian else "<"
    img = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order) if itemsize > 1 else dtype)
    img = img.reshape(height, width, channels) if channels > 1 else img.reshape(height, width)
    if itemsize > 1:
        img = (img.astype(np.uint16) >> 8).astype(np.uint8)  # keep the 8 most significant bits
    if encoding in ("bgr8", "8UC3"):
        img = img[..., ::-1]
    elif encoding == "rgba8":
        img = img[..., :3]
    elif encoding == "bgra8":
        img = img[..., 2::-1]
    return np.ascontiguousarray(img)


def _check_pixels(height: int, width: int, what: str) -> None:
    if height * width > MAX_IMAGE_PIXELS:
        raise DataError(f"{what} of {width}x{height} pixels is over the limit of {MAX_IMAGE_PIXELS} pixels")


def encoded_size(buf: np.ndarray) -> tuple[int, int] | None:
    """(height, width) from a PNG or JPEG header, without decoding; None for other formats
    or a header too short to say."""
    head = buf[:24].tobytes()
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        if len(head) < 24 or head[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", head[16:24])
        return height, width
    if not head.startswith(b"\xff\xd8"):
        return None
    data = buf.tobytes()
    pos = 2
    while pos + 4 <= len(data):  # marker segments up to the frame header (SOFn)
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2:pos + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if pos + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[pos + 5:pos + 9])
            return height, width
        pos += 2 + length
    return None


def decode_encoded(data, what: str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """An encoded image (PNG, JPEG, or whatever OpenCV reads) as OpenCV decodes it; one
    DataError naming `what` for empty, oversized, corrupt or unreadable data."""
    buf = _as_bytes(data)
    if buf.size == 0:
        raise DataError(f"{what} is empty")
    size = encoded_size(buf)
    if size is not None:
        if 0 in size:
            raise DataError(f"{what} has zero size ({size[1]}x{size[0]})")
        _check_pixels(*size, what)
    try:
        img = cv2.imdecode(buf, flags)
    except cv2.error as exc:  # (e.g. OpenCV's own size limit for formats read without a header here)
        raise DataError(f"{what} could not be decoded ({_first_line(exc)})") from None
    if img is None or img.size == 0:
        raise DataError(f"{what} could not be decoded (corrupt or unsupported data)")
    return img


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    for line in text.splitlines():
        if "error:" in line:  # OpenCV's "... error: (-215:Assertion failed) ... in function ..."
            return line.split("error:", 1)[1].strip()[:200]
    return text.splitlines()[0][:200] if text else type(exc).__name__


def read_image_file(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """An image file as OpenCV decodes it (DataError naming the file when it cannot be read)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"cannot read image {path}: {exc.strerror or exc}") from None
    return decode_encoded(data, f"image {path}", flags)


def decode_compressed(fmt: str, data) -> np.ndarray:
    """uint8 HxW or HxWx3 RGB from a CompressedImage (jpeg or png)."""
    kind = fmt.lower()
    if not any(k in kind for k in ("jpeg", "jpg", "png")):
        raise DataError(f"unsupported compressed image format {fmt!r} (jpeg or png)")
    return opencv_to_uint8_rgb(decode_encoded(data, f"compressed image ({fmt})"))


def opencv_to_uint8_rgb(img: np.ndarray) -> np.ndarray:
    """An image as OpenCV decodes it (BGR/BGRA, 8 or 16 bit) -> uint8 mono or RGB."""
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def encode_image_fields(image: np.ndarray) -> dict:
    """Fields of a raw Image for an uint8 mono or RGB array (mono8 / rgb8)."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError("expected an uint8 HxW or HxWx3 image")
    enc = "mono8" if image.ndim == 2 else "rgb8"
    h, w = image.shape[:2]
    return {"height": h, "width": w, "encoding": enc, "is_bigendian": 0,
            "step": w * (1 if image.ndim == 2 else 3), "data": image.reshape(-1)}
