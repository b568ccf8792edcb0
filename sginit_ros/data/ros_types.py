"""Message builders on the rosbags Jazzy typestore (no rclpy needed)."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.spatial.transform import Rotation

from sginit_ros.data.image_codec import encode_image_fields

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _t(name):
    return typestore().types[name]


def header(stamp_ns: int, frame_id: str):
    Time = _t("builtin_interfaces/msg/Time")
    return _t("std_msgs/msg/Header")(stamp=Time(sec=int(stamp_ns // 1_000_000_000),
                                                nanosec=int(stamp_ns % 1_000_000_000)), frame_id=frame_id)


def stamp_to_ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_msg(image: np.ndarray, stamp_ns: int, frame_id: str):
    return _t(IMAGE)(header=header(stamp_ns, frame_id), **encode_image_fields(image))


def camera_info_msg(K: np.ndarray, size_hw: tuple[int, int], stamp_ns: int, frame_id: str,
                    distortion_model: str = "plumb_bob", d=(0.0,) * 5):
    K = np.asarray(K, dtype=np.float64)
    P = np.hstack([K, np.zeros((3, 1))])
    roi = _t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return _t(CAMERA_INFO)(header=header(stamp_ns, frame_id), height=int(size_hw[0]), width=int(size_hw[1]),
                           distortion_model=distortion_model, d=np.asarray(d, dtype=np.float64), k=K.ravel().copy(),
                           r=np.eye(3).ravel(), p=P.ravel(), binning_x=0, binning_y=0, roi=roi)


def odometry_msg(T: np.ndarray, stamp_ns: int, frame_id: str, child_frame_id: str):
    types = typestore().types
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=types["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                          w=float(q[3])))
    vec = types["geometry_msgs/msg/Vector3"]
    twist = types["geometry_msgs/msg/Twist"](linear=vec(x=0.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0))
    return _t(ODOMETRY)(
        header=header(stamp_ns, frame_id), child_frame_id=child_frame_id,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def depth_from_inv_depth(inv: np.ndarray) -> np.ndarray:
    """float32 depth with NaN where the inverse depth is unusable (REP 118)."""
    inv = np.asarray(inv, dtype=np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(np.isfinite(inv) & (inv > 1e-6), 1.0 / inv, np.nan)
    return depth.astype(np.float32)


def depth_image_msg(depth: np.ndarray, stamp_ns: int, frame_id: str):
    """32FC1 depth in metres (REP 118; NaN where unknown)."""
    depth = np.ascontiguousarray(depth, dtype="<f4")
    h, w = depth.shape
    return _t(IMAGE)(header=header(stamp_ns, frame_id), height=h, width=w, encoding="32FC1", is_bigendian=0,
                     step=4 * w, data=depth.view(np.uint8).reshape(-1))


def path_msg(poses: np.ndarray, stamps_ns, frame_id: str):
    types = typestore().types
    out = []
    for T, t in zip(poses, stamps_ns):
        odom = odometry_msg(T, int(t), frame_id, "")
        out.append(types["geometry_msgs/msg/PoseStamped"](header=odom.header, pose=odom.pose.pose))
    return types["nav_msgs/msg/Path"](header=header(int(stamps_ns[-1]) if len(stamps_ns) else 0, frame_id),
                                      poses=out)


def pose_to_matrix(pose) -> np.ndarray:
    """geometry_msgs/Pose (either flavour) -> 4x4."""
    T = np.eye(4)
    q = pose.orientation
    T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    T[:3, 3] = [pose.position.x, pose.position.y, pose.position.z]
    return T
