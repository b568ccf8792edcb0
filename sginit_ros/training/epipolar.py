"""Label-free rotation targets for PoseNet from classical two-view geometry: DIS
flow between consecutive training frames, then the essential matrix (5-point
USAC). PoseNet's photometric loss alone leaves the rotation output at its
initial ~0 on a CPU budget (measured: 0.04 deg/frame on turns of 4.5 deg/frame
after 700 steps, while the translation direction was learned to cos 0.999)."""
from __future__ import annotations

import cv2
import numpy as np

from sginit_ros.geometry.flow import make_dis, photometric_check
from sginit_ros.geometry.two_view import relative_pose_from_flow


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(R)[0].ravel()


def consecutive_rotations(images: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For frames t, t+1 of an N×H×W×3 recording: the rotation vector of T_{t+1,t}
    (PoseNet's net(t, t+1) convention), (N-1, 3) float32, and whether the two-view
    geometry gave one, (N-1,) bool (too little parallax or too few inliers: no)."""
    dis = make_dis("medium")
    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in images]
    rot = np.zeros((len(images) - 1, 3), np.float32)
    valid = np.zeros(len(images) - 1, bool)
    for t in range(len(images) - 1):
        flow = dis.calc(grey[t], grey[t + 1], None)
        found = relative_pose_from_flow(*photometric_check(grey[t], grey[t + 1], flow), K.astype(np.float64),
                                        stride=4, min_parallax=0.5)
        if found is not None:
            rot[t], valid[t] = _rotation_vector(found[0][:3, :3]), True
    return rot, valid


def mirror_rotations(rot):
    """A horizontally mirrored image pair turns the other way: (rx, ry, rz) -> (rx, -ry, -rz)."""
    out = rot.clone()
    out[..., 1:] = -out[..., 1:]
    return out
