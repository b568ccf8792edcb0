"""rclpy messages <-> numpy, built on the shared codecs in data/image_codec.py."""
from __future__ import annotations

import numpy as np

from sginit_ros.data.frame import DataError
from sginit_ros.data.image_codec import decode_compressed, decode_image


def image_from_msg(msg) -> np.ndarray:
    """uint8 mono or RGB array from sensor_msgs/Image or CompressedImage; DataError if malformed."""
    if hasattr(msg, "format"):
        return decode_compressed(msg.format, msg.data)
    return decode_image(msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step, msg.data)


def camera_info_to_K(msg) -> tuple[np.ndarray, tuple[int, int]]:
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"camera_info has an invalid camera matrix K={K.ravel().tolist()}")
    return K, (int(msg.height), int(msg.width))
