import cv2
import numpy as np
import pytest

from sginit_ros.data.frame import Frame, resize_frame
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


def test_scale_intrinsics_identity_and_inverse():
    K = kitti_like_intrinsics(192, 640)
    assert np.allclose(scale_intrinsics(K, (192, 640), (192, 640)), K)
    assert np.allclose(scale_intrinsics(scale_intrinsics(K, (192, 640), (370, 1226)), (370, 1226), (192, 640)), K)


def test_parse_size():
    assert parse_size("192x640") == (192, 640)
    with pytest.raises(ValueError, match="HEIGHTxWIDTH"):
        parse_size("640")
