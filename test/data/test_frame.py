import cv2
import numpy as np
import pytest

from sginit_ros.data.frame import Frame, crop_box, fit_frame, resize_frame
from sginit_ros.geometry.camera import kitti_like_intrinsics, parse_size, scale_intrinsics


def _project(K, p):
    return K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]


def test_resize_scales_K_so_points_land_on_the_same_content():
    K = kitti_like_intrinsics(192, 640)
    img = np.zeros((192, 640), np.uint8)
    point = np.array([1.3, -0.4, 7.0])
    u, v = _project(K, point)
    cv2.rectangle(img, (int(u) - 4, int(v) - 4), (int(u) + 4, int(v) + 4), 255, -1)  # a 9x9 blob at (u, v)
    frame = Frame(img, 0, K, 0)
    small = resize_frame(frame, (96, 320))
    us, vs = _project(small.K, point)
    ys, xs = np.nonzero(small.image > 0)
    w = small.image[ys, xs].astype(float)
    # The blob's centroid after resizing is where the scaled K projects the point.
    assert abs((xs * w).sum() / w.sum() - us) < 0.3 + abs(int(u) - u) / 2
    assert abs((ys * w).sum() / w.sum() - vs) < 0.3 + abs(int(v) - v) / 2
    assert small.K[0, 0] == pytest.approx(K[0, 0] / 2)


def test_cropping_to_the_working_aspect_keeps_points_on_their_content():
    K = np.array([[497.0, 0, 323.1], [0, 497.0, 247.1], [0, 0, 1]])  # a 4:3 camera (malaga07's)
    img = np.zeros((480, 640), np.uint8)
    point = np.array([0.8, 0.15, 6.0])
    u, v = _project(K, point)
    cv2.rectangle(img, (int(u) - 6, int(v) - 6), (int(u) + 6, int(v) + 6), 255, -1)
    frame = Frame(img, 0, K, 0)
    assert crop_box((480, 640), (96, 320), 0.64) == (211, 0, 192, 640)  # a 640x192 band, not a squash
    assert crop_box((370, 1400), (192, 640), 0.5) == (0, 83, 370, 1233)  # wider: centred columns
    fitted = fit_frame(frame, (96, 320), 0.64)
    us, vs = _project(fitted.K, point)
    ys, xs = np.nonzero(fitted.image > 0)
    w = fitted.image[ys, xs].astype(float)
    assert abs((xs * w).sum() / w.sum() - us) < 0.5 and abs((ys * w).sum() / w.sum() - vs) < 0.5
    assert fitted.K[0, 0] == pytest.approx(fitted.K[1, 1])  # nothing squashed
    assert fit_frame(frame, (96, 320)).K[0, 0] != pytest.approx(fit_frame(frame, (96, 320)).K[1, 1])  # (the default)
    assert crop_box((96, 320), (96, 320), 0.3) == (0, 0, 96, 320)


def test_scale_intrinsics_identity_and_inverse():
    K = kitti_like_intrinsics(192, 640)
    assert np.allclose(scale_intrinsics(K, (192, 640), (192, 640)), K)
    assert np.allclose(scale_intrinsics(scale_intrinsics(K, (192, 640), (370, 1226)), (370, 1226), (192, 640)), K)


def test_parse_size():
    assert parse_size("192x640") == (192, 640)
    with pytest.raises(ValueError, match="HEIGHTxWIDTH"):
        parse_size("640")
