"""sensor_msgs/Image and CompressedImage payloads <-> numpy, shared by the bag
reader and the ROS node (both message flavours have the same field names)."""
from __future__ import annotations

import cv2
import numpy as np

from sginit_ros.data.frame import DataError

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
    channels, dtype = ENCODINGS[encoding]
    itemsize = np.dtype(dtype).itemsize
    row_bytes = width * channels * itemsize
    if step < row_bytes:
        raise DataError(f"image step {step} is smaller than width x pixel size ({row_bytes})")
    buf = _as_bytes(data)
    if buf.size < step * height:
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


def decode_compressed(fmt: str, data) -> np.ndarray:
    """uint8 HxW or HxWx3 RGB from a CompressedImage (jpeg or png)."""
    kind = fmt.lower()
    if not any(k in kind for k in ("jpeg", "jpg", "png")):
        raise DataError(f"unsupported compressed image format {fmt!r} (jpeg or png)")
    img = cv2.imdecode(_as_bytes(data), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"compressed image ({fmt}) could not be decoded")
    return opencv_to_uint8_rgb(img)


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
