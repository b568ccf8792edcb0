"""rclpy messages <-> numpy, built on the shared codecs in data/image_codec.py (camera_info:
data/calibration.py's calibration_from_msg)."""
from __future__ import annotations

import numpy as np

from sginit_ros.data.image_codec import decode_compressed, decode_image


def image_from_msg(msg) -> np.ndarray:
    """uint8 mono or RGB array from sensor_msgs/Image or CompressedImage; DataError if malformed."""
    if hasattr(msg, "format"):
        return decode_compressed(msg.format, msg.data)
    return decode_image(msg.height, msg.width, msg.encoding, msg.is_bigendian, msg.step, msg.data)
