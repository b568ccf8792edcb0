"""The unit every source yields and the engine consumes."""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from sginit_ros.geometry.camera import scale_intrinsics


class DataError(RuntimeError):
    """Bad input data: the message names the file or topic at fault."""


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # uint8, HxW (mono) or HxWx3 (RGB)
    stamp_ns: int
    K: np.ndarray  # 3x3 intrinsics at this image's size
    index: int

    @property
    def size(self) -> tuple[int, int]:
        return self.image.shape[0], self.image.shape[1]


def resize_frame(frame: Frame, size: tuple[int, int]) -> Frame:
    """Resize to (height, width), scaling K with the image."""
    if frame.size == tuple(size):
        return frame
    h, w = size
    shrinking = h * w < frame.size[0] * frame.size[1]
    image = cv2.resize(frame.image, (w, h), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    return replace(frame, image=image, K=scale_intrinsics(frame.K, frame.size, (h, w)))
