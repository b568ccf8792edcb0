"""A live view of a run in Foxglove (foxglove-sdk's WebSocket server): the camera image, the newest
keyframe's depth, the odometry pose, the keyframe path and the odom -> camera transform. vo_node
serves it with foxglove.enabled; `sginit run --view` while it processes a recording. Open
Foxglove, "Open connection", ws://HOST:PORT (127.0.0.1:8765 by default: nothing listens beyond
loopback unless foxglove.host says so).

Channels: /camera/image (RawImage), /sginit/keyframe_depth (RawImage 32FC1, metres, NaN = none),
/sginit/pose (PoseInFrame in odom), /sginit/path (PosesInFrame in odom), /tf (FrameTransforms)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sginit_ros.data.frame import DataError

TOPICS = ("/camera/image", "/sginit/keyframe_depth", "/sginit/pose", "/sginit/path", "/tf")


def _stamp(ns: int):
    from foxglove.messages import Timestamp

    return Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def _pose(T: np.ndarray):
    from foxglove.messages import Pose, Quaternion, Vector3

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return Pose(position=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                orientation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def _image(stamp_ns: int, frame_id: str, array: np.ndarray, encoding: str):
    from foxglove.messages import RawImage

    array = np.ascontiguousarray(array)
    return RawImage(timestamp=_stamp(stamp_ns), frame_id=frame_id, width=array.shape[1], height=array.shape[0],
                    encoding=encoding, step=array.strides[0], data=array.tobytes())


class FoxgloveView:
    """Call from one thread at a time (the worker, or `sginit run`'s loop); close() stops the server."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, odom_frame: str = "odom"):
        try:
            import foxglove
            from foxglove import channels
        except ImportError as exc:  # pragma: no cover - a pinned dependency
            raise DataError("the Foxglove view needs the foxglove-sdk package") from exc
        self.odom_frame = odom_frame
        self.context = foxglove.Context()  # (its own: two views in one process do not share channels)
        try:
            self.server = foxglove.start_server(name="sginit_ros", host=host, port=port, context=self.context)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types for bind failures
            raise DataError(f"cannot serve the Foxglove view on {host}:{port}: {exc}") from None
        self.port = self.server.port
        ctx = self.context
        self.image = channels.RawImageChannel(TOPICS[0], context=ctx)
        self.depth = channels.RawImageChannel(TOPICS[1], context=ctx)
        self.pose = channels.PoseInFrameChannel(TOPICS[2], context=ctx)
        self.path = channels.PosesInFrameChannel(TOPICS[3], context=ctx)
        self.tf = channels.FrameTransformsChannel(TOPICS[4], context=ctx)

    def frame(self, stamp_ns: int, image: np.ndarray, T_odom_cam: np.ndarray, camera_frame: str) -> None:
        """A tracked frame: its image, its pose and the odom -> camera transform."""
        from foxglove.messages import FrameTransform, FrameTransforms, PoseInFrame, Quaternion, Vector3

        if image.dtype == np.uint8:
            self.image.log(_image(stamp_ns, camera_frame, image, "rgb8" if image.ndim == 3 else "mono8"),
                           log_time=stamp_ns)
        pose = _pose(T_odom_cam)
        self.pose.log(PoseInFrame(timestamp=_stamp(stamp_ns), frame_id=self.odom_frame, pose=pose), log_time=stamp_ns)
        x, y, z, w = Rotation.from_matrix(T_odom_cam[:3, :3]).as_quat()
        tf = FrameTransform(timestamp=_stamp(stamp_ns), parent_frame_id=self.odom_frame, child_frame_id=camera_frame,
                            translation=Vector3(x=float(T_odom_cam[0, 3]), y=float(T_odom_cam[1, 3]),
                                                z=float(T_odom_cam[2, 3])),
                            rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))
        self.tf.log(FrameTransforms(transforms=[tf]), log_time=stamp_ns)

    def keyframes(self, stamp_ns: int, history: list[tuple[int, np.ndarray]], depth: np.ndarray | None,
                  camera_frame: str) -> None:
        """The refined keyframe path (stamp, T_odom_cam) and the newest keyframe's depth (metres)."""
        from foxglove.messages import PosesInFrame

        self.path.log(PosesInFrame(timestamp=_stamp(stamp_ns), frame_id=self.odom_frame,
                                   poses=[_pose(T) for _, T in history]), log_time=stamp_ns)
        if depth is not None:
            self.depth.log(_image(stamp_ns, camera_frame, depth.astype(np.float32), "32FC1"), log_time=stamp_ns)

    def close(self) -> None:
        self.server.stop()
