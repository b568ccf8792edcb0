"""What vo_node publishes: nav_msgs/Odometry, nav_msgs/Path, keyframe depth
(sensor_msgs/Image 32FC1), /tf when tf2_msgs exists, and the same messages
into an MCAP bag when recording.

Pose convention: the odom frame is where the camera (or, with base_frame, the
base) was at the first frame; with T_base_cam the extrinsic,
T_odom_base(t) = T_base_cam · T_world_cam(t) · T_base_cam⁻¹. Monocular VO has no
metric scale: positions and velocities are in map units.

Covariance (REP 103/105): the pose's is of its position in the odom frame and its rotation about
odom's fixed axes, from the estimate (frontend/covariance.py: the BA's information, the scale's
drift, accumulated along the path); the twist's is in the child frame, from the frame's own
relative uncertainty over the frame interval. Without information (initialising, lost) both are
diagonal UNCERTAIN_VAR.
"""
from __future__ import annotations

import threading

import numpy as np
from scipy.spatial.transform import Rotation

from sginit_ros.data.ros_types import depth_from_inv_depth
from sginit_ros.frontend import covariance as cov
from sginit_ros.ros.inputs import DEFAULT_CAMERA_FRAME

UNCERTAIN_VAR = cov.UNCERTAIN_VAR


def extrinsic_matrix(xyz_quat: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(xyz_quat[3:7]).as_matrix()
    T[:3, 3] = xyz_quat[:3]
    return T


def child_pose(T_world_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    return T_base_cam @ T_world_cam @ np.linalg.inv(T_base_cam)


def twist_between(T_prev: np.ndarray, T_curr: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear and angular velocity in the child frame (REP 105 Odometry twist)."""
    if dt <= 0:
        return np.zeros(3), np.zeros(3)
    delta = np.linalg.inv(T_prev) @ T_curr
    return delta[:3, 3] / dt, Rotation.from_matrix(delta[:3, :3]).as_rotvec() / dt


def pose_covariance(result, T_child: np.ndarray, T_base_cam: np.ndarray | None) -> list[float]:
    """Odometry.pose.covariance (row-major 6x6) of a TrackResult's pose as published (T_child)."""
    if result.status.value != "tracking" or result.covariance is None:
        return cov.uncertain().ravel().tolist()
    c = result.covariance if T_base_cam is None else cov.conjugated(result.covariance, T_base_cam)
    return cov.ros_pose_covariance(T_child, c).ravel().tolist()


def twist_covariance(result, T_child: np.ndarray, T_base_cam: np.ndarray | None, dt: float) -> list[float]:
    """Odometry.twist.covariance: the frame's own relative covariance (the previous frame's assumed
    alike and independent) over dt, in the child frame."""
    rel = result.relative_covariance
    if result.status.value != "tracking" or rel is None or dt <= 0:
        return cov.uncertain().ravel().tolist()
    if T_base_cam is not None:
        rel = cov.conjugated(rel, T_base_cam)
    A = cov.adjoint(np.linalg.inv(T_child))  # world-frame perturbation -> the child frame's
    return (2.0 * A @ rel @ A.T / dt ** 2).ravel().tolist()


def stamp_msg(ns: int):
    """builtin_interfaces/Time of a nanosecond stamp."""
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def _pose_msg(T: np.ndarray):
    from geometry_msgs.msg import Pose

    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in T[:3, 3])
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def _try_tf_message():
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


class OutputPublisher:
    """Publishers of one node; `publish(output)` is called from the worker thread.
    map_in_background: the keyframes' Path and depth come from publish_map(vo), called
    by the mapper thread once they are optimised, instead of with the keyframe's pose."""

    def __init__(self, node, cfg, recorder=None, map_in_background: bool = False, view=None):
        from nav_msgs.msg import Odometry, Path
        from sensor_msgs.msg import Image

        self.view = view  # a FoxgloveView (sginit_ros/viewer.py), or None
        self.node = node
        self.cfg = cfg
        self.recorder = recorder
        self.T_base_cam = extrinsic_matrix(cfg.frames.base_from_camera) if cfg.frames.base_frame else np.eye(4)
        self.odom_pub = node.create_publisher(Odometry, "~/odometry", 10)
        self.path_pub = node.create_publisher(Path, "~/path", 1)
        self.depth_pub = node.create_publisher(Image, "~/keyframe_depth", 1) if cfg.output.publish_depth else None
        self.TFMessage = _try_tf_message() if cfg.frames.publish_tf else None
        self.tf_pub = node.create_publisher(self.TFMessage, "/tf", 10) if self.TFMessage else None
        if cfg.frames.publish_tf and self.TFMessage is None:
            node.get_logger().info("tf2_msgs is not importable (pip-only ROS install): /tf is not published; "
                                   "Odometry carries the same transform")
        self.topics = {"odometry": self.odom_pub.topic_name, "path": self.path_pub.topic_name,
                       "keyframe_depth": self.depth_pub.topic_name if self.depth_pub else None}
        self._prev = None  # (stamp_ns, T) of the last published pose
        self.map_in_background = map_in_background
        self._image_frame = ""  # the latest image's frame_id (the depth's frame for publish_map)
        self._path_cache: dict[int, tuple[bytes, object]] = {}  # keyframe stamp -> (pose bytes, PoseStamped)
        self._map_lock = threading.Lock()
        self.counts = {"odometry": 0, "path": 0, "keyframe_depth": 0, "tf": 0}

    def _child_frame(self, image_frame: str) -> str:
        return self.cfg.frames.base_frame or self._camera_frame(image_frame)

    def _camera_frame(self, image_frame: str) -> str:
        return self.cfg.frames.camera_frame or image_frame or DEFAULT_CAMERA_FRAME

    def _send(self, pub, msg, key: str, stamp_ns: int) -> None:
        if self.recorder is not None:  # first: a publish failing at shutdown must not lose the record
            self.recorder.write(pub.topic_name, msg, stamp_ns)
        pub.publish(msg)
        self.counts[key] += 1

    def reset(self) -> None:
        self._prev = None
        self._path_cache = {}

    def publish(self, output, vo) -> None:
        from nav_msgs.msg import Odometry

        res = output.result
        stamp_ns = res.stamp_ns
        child = self._child_frame(output.item.frame_id)
        T = child_pose(res.T_world_cam, self.T_base_cam)
        odom = Odometry()
        odom.header.stamp = stamp_msg(stamp_ns)
        odom.header.frame_id = self.cfg.frames.odom_frame
        odom.child_frame_id = child
        odom.pose.pose = _pose_msg(T)
        base = self.T_base_cam if self.cfg.frames.base_frame else None
        odom.pose.covariance = pose_covariance(res, T, base)
        if self._prev is not None and output.reset_reason is None:
            dt = (stamp_ns - self._prev[0]) / 1e9
            v, w = twist_between(self._prev[1], T, dt)
            odom.twist.twist.linear.x, odom.twist.twist.linear.y, odom.twist.twist.linear.z = (float(x) for x in v)
            odom.twist.twist.angular.x, odom.twist.twist.angular.y, odom.twist.twist.angular.z = (float(x) for x in w)
            odom.twist.covariance = twist_covariance(res, T, base, dt)
        else:
            odom.twist.covariance = cov.uncertain().ravel().tolist()
        self._prev = (stamp_ns, T)
        self._send(self.odom_pub, odom, "odometry", stamp_ns)
        if self.tf_pub is not None:
            from geometry_msgs.msg import TransformStamped

            tf = TransformStamped()
            tf.header = odom.header
            tf.child_frame_id = child
            p = odom.pose.pose
            tf.transform.translation.x, tf.transform.translation.y, tf.transform.translation.z = \
                p.position.x, p.position.y, p.position.z
            tf.transform.rotation = p.orientation
            self._send(self.tf_pub, self.TFMessage(transforms=[tf]), "tf", stamp_ns)
        self._image_frame = output.item.frame_id
        if self.view is not None:
            self.view.frame(stamp_ns, output.item.frame.image, T, child)
        if res.is_keyframe and not self.map_in_background:
            self._publish_map(vo, stamp_ns, res.inv_depth)

    def publish_map(self, vo) -> None:
        """Path and the newest optimised keyframe's depth, after a background mapping run."""
        newest = vo.newest_mapped_keyframe()
        if newest is None:
            return
        with self._map_lock:  # (a reset's flush may publish from another thread)
            self._publish_map(vo, *newest)

    def _publish_map(self, vo, stamp_ns: int, inv_depth: np.ndarray | None) -> None:
        history = vo.keyframe_history(self.cfg.output.path_max_length)
        self._publish_path(history, stamp_ns)
        frame = self._camera_frame(self._image_frame)
        if self.depth_pub is not None and inv_depth is not None:
            self._publish_depth(inv_depth, stamp_ns, frame)
        if self.view is not None:
            self.view.keyframes(stamp_ns, [(t, child_pose(T, self.T_base_cam)) for t, T in history],
                                None if inv_depth is None else depth_from_inv_depth(inv_depth), frame)

    def _publish_path(self, history, stamp_ns: int) -> None:
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path

        path = Path()
        path.header.stamp = stamp_msg(stamp_ns)
        path.header.frame_id = self.cfg.frames.odom_frame
        # Keyframes that left the window no longer move: their PoseStamped is reused (building
        # ~1000 of them took ~95 ms per keyframe, starving the tracking thread).
        cache = {}
        for kf_stamp, T_world_cam in history:
            key = T_world_cam.tobytes()
            hit = self._path_cache.get(kf_stamp)
            if hit is not None and hit[0] == key:
                ps = hit[1]
            else:
                ps = PoseStamped()
                ps.header.stamp = stamp_msg(kf_stamp)
                ps.header.frame_id = self.cfg.frames.odom_frame
                ps.pose = _pose_msg(child_pose(T_world_cam, self.T_base_cam))
            cache[kf_stamp] = (key, ps)
        self._path_cache = cache
        path.poses = [ps for _, ps in cache.values()]
        self._send(self.path_pub, path, "path", stamp_ns)

    def _publish_depth(self, inv_depth: np.ndarray, stamp_ns: int, frame_id: str) -> None:
        from sensor_msgs.msg import Image

        depth = depth_from_inv_depth(inv_depth)
        msg = Image(height=depth.shape[0], width=depth.shape[1], encoding="32FC1", is_bigendian=0,
                    step=depth.shape[1] * 4)
        msg.header.stamp = stamp_msg(stamp_ns)
        msg.header.frame_id = frame_id
        msg.data = depth.tobytes()
        self._send(self.depth_pub, msg, "keyframe_depth", stamp_ns)
