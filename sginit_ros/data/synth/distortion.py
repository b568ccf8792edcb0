"""A distorted camera's view of a synthetic drive, for tests and benchmarks of undistortion.

The renderer is a pinhole camera. A camera with lens distortion (K, model, D) is made
from a render at twice the size: each of its pixels samples that render where its
undistorted ray lands, so its image is as sharp as a direct render, and the pinhole
drive to compare with is the same render box-filtered to the working size."""
from __future__ import annotations

import cv2
import numpy as np

from sginit_ros.geometry.camera import scale_intrinsics


def undistorted_pixels(K: np.ndarray, model: str, D, size: tuple[int, int]) -> np.ndarray:
    """(h, w, 2) pinhole pixel coordinates (same K) of every pixel of the distorted image."""
    h, w = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    D = np.asarray(D, dtype=np.float64)
    if model == "equidistant":
        und = cv2.fisheye.undistortPoints(pts, K, D, P=K)
    else:
        und = cv2.undistortPoints(pts, K, D, None, None, K,
                                  (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9))
    return und.reshape(h, w, 2)


def distorted_view(image_2x: np.ndarray, K: np.ndarray, model: str, D, size: tuple[int, int],
                   table: np.ndarray | None = None) -> np.ndarray:
    """The distorted camera's image (K at `size`) from a pinhole render at twice `size`.
    table: undistorted_pixels(K, model, D, size), to reuse over a drive."""
    if table is None:
        table = undistorted_pixels(K, model, D, size)
    two = (np.asarray(image_2x.shape[:2]) / np.asarray(size)).tolist()
    xy = ((table + 0.5) * np.array([two[1], two[0]]) - 0.5).astype(np.float32)
    return cv2.remap(image_2x, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def pinhole_view(image_2x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The pinhole camera's image at `size` from the same render (a box filter, as the renderer's
    own supersampling)."""
    return cv2.resize(image_2x, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def half_size_K(K_2x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """K at `size` of a render made at twice it."""
    return scale_intrinsics(K_2x, (2 * size[0], 2 * size[1]), size)


KITTI_LIKE = ("plumb_bob", (-0.25, 0.08, 0.001, -0.001, 0.0))  # a barrel distortion like KITTI's cameras'


class DriveFrames(list):
    """Frames of a rendered drive in memory, with its ground truth (a frame source)."""
    gt_poses = None


def drive_pair(preset: str, seed: int, frames: int, size: tuple[int, int], model: str, D):
    """(pinhole frames, distorted frames) of one drive, both DriveFrames with the ground truth."""
    from sginit_ros.data.frame import Frame
    from sginit_ros.data.synthetic import SyntheticSource

    big = SyntheticSource(preset, frames=frames, seed=seed, size=(2 * size[0], 2 * size[1]), supersample=1)
    K = half_size_K(big[0].K, size)
    table = undistorted_pixels(K, model, D, size)
    pinhole, distorted = DriveFrames(), DriveFrames()
    for f in big:
        pinhole.append(Frame(pinhole_view(f.image, size), f.stamp_ns, K, f.index))
        distorted.append(Frame(distorted_view(f.image, K, model, D, size, table), f.stamp_ns, K, f.index))
    pinhole.gt_poses = distorted.gt_poses = big.gt_poses
    return pinhole, distorted
