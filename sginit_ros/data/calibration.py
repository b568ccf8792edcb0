"""A camera's calibration as sensor_msgs/CameraInfo carries it (K, size, distortion
model and D), checked once, and the undistortion of its images before tracking.

The engine assumes a pinhole camera: images of a camera with distortion are remapped
to the same K without it (remap tables built once per calibration and image size).
Both the ROS node and the bag reader build their calibrations here."""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from sginit_ros.data.frame import DataError
from sginit_ros.geometry.camera import scale_intrinsics

# camera_info distortion models (REP 104 / image_geometry) -> the number of D coefficients OpenCV takes
DISTORTION_MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


@dataclass(frozen=True)
class Calibration:
    K: np.ndarray  # 3x3 at `size`
    size: tuple[int, int]  # (height, width) the calibration is for
    model: str = ""  # "" = no distortion
    D: tuple[float, ...] = ()
    _maps: dict = field(default_factory=dict, compare=False, repr=False)  # image size -> remap tables

    @property
    def distorted(self) -> bool:
        return bool(self.model)

    def K_at(self, size: tuple[int, int]) -> np.ndarray:
        """K for images of `size` (camera_info of another binning scales with the image)."""
        return self.K.copy() if tuple(size) == self.size else scale_intrinsics(self.K, self.size, size)

    def undistort(self, image: np.ndarray) -> np.ndarray:
        """The image as a pinhole camera with the same K would see it (as is without distortion)."""
        if not self.distorted:
            return image
        size = image.shape[:2]
        maps = self._maps.get(size)
        if maps is None:
            maps = self._maps[size] = self._remap_tables(size)
        return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _remap_tables(self, size: tuple[int, int]):
        K = self.K_at(size)
        D = np.array(self.D, dtype=np.float64)
        wh = (size[1], size[0])
        if self.model == "equidistant":
            return cv2.fisheye.initUndistortRectifyMap(K, D, np.eye(3), K, wh, cv2.CV_16SC2)
        return cv2.initUndistortRectifyMap(K, D, np.eye(3), K, wh, cv2.CV_16SC2)


def parse_calibration(k, d, model: str, height: int, width: int, what: str = "camera_info") -> Calibration:
    """A checked Calibration from camera_info fields; DataError naming `what` for a camera matrix
    that is not finite and positive, a zero size, or a distortion that cannot be applied."""
    K = np.asarray(k, dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise DataError(f"{what}: camera matrix K needs 9 numbers, got {K.size}")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"{what}: invalid camera matrix K={K.ravel().tolist()}")
    if int(height) <= 0 or int(width) <= 0:
        raise DataError(f"{what}: image size {width}x{height} is zero; K needs the size it was calibrated at")
    D = np.asarray(d, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(D)):
        raise DataError(f"{what}: distortion coefficients D={D.tolist()} are not finite")
    model = (model or "").strip()
    if not D.size or not np.any(D):
        if model and model not in DISTORTION_MODELS:
            raise DataError(f"{what}: unknown distortion model {model!r} "
                            f"(supported: {', '.join(DISTORTION_MODELS)})")
        return Calibration(K, (int(height), int(width)))  # a pinhole camera, or already rectified
    if model not in DISTORTION_MODELS:
        raise DataError(f"{what}: distortion model {model!r} with D={D.tolist()} cannot be applied "
                        f"(supported: {', '.join(DISTORTION_MODELS)})")
    wanted = DISTORTION_MODELS[model]
    if D.size > wanted and np.any(D[wanted:]):
        raise DataError(f"{what}: {model} takes {wanted} coefficients, D has {D.size} "
                        f"({D.tolist()})")
    D = np.pad(D[:wanted], (0, max(0, wanted - D.size)))
    return Calibration(K, (int(height), int(width)), model, tuple(float(v) for v in D))


def calibration_from_msg(msg, what: str = "camera_info") -> Calibration:
    """From a CameraInfo message (rclpy's or rosbags'; the fields are the same)."""
    return parse_calibration(msg.k, msg.d, msg.distortion_model, msg.height, msg.width, what)
