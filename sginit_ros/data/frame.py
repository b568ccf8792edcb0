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


def crop_box(src_hw: tuple[int, int], dst_hw: tuple[int, int], center_y: float) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the largest window of src with dst's aspect ratio: full width
    and a band of rows centred at center_y (a fraction of the height) for a taller image, full
    height and centred columns for a wider one."""
    H, W = src_hw
    h, w = dst_hw
    if W * h < w * H:  # taller than the working aspect: a band of rows
        band = max(1, min(H, round(W * h / w)))
        top = min(max(round(center_y * H - band / 2), 0), H - band)
        return top, 0, band, W
    cols = max(1, min(W, round(H * w / h)))
    return 0, (W - cols) // 2, H, cols


def fit_frame(frame: Frame, size: tuple[int, int], crop_center_y: float = -1.0) -> Frame:
    """The frame at the working size: resized (K scaled per axis), or with crop_center_y >= 0
    first cropped to the working aspect ratio (crop_box) so that nothing is squashed."""
    if crop_center_y >= 0 and frame.size != tuple(size):
        top, left, h, w = crop_box(frame.size, size, crop_center_y)
        if (h, w) != frame.size:
            K = frame.K.copy()
            K[0, 2] -= left
            K[1, 2] -= top
            frame = replace(frame, image=np.ascontiguousarray(frame.image[top:top + h, left:left + w]), K=K)
    return resize_frame(frame, size)
