"""`vo_node`: the rclpy node (`ros2 run sginit_ros vo_node`).

This build receives and validates the camera stream (image + camera_info,
SensorData QoS), gates images on camera_info, counts what it skips, and
publishes /diagnostics. The tracking engine attaches to `_on_frame`.
"""
from __future__ import annotations

import sys
import time

from sginit_ros.config import ConfigError, SginitConfig, flatten

USAGE = """usage: vo_node [--help] [--ros-args ...]

Monocular dense visual odometry node (sginit_ros).

Subscribes:  input.image_topic (sensor_msgs/Image, or CompressedImage when
             input.compressed), input.camera_info_topic (sensor_msgs/CameraInfo)
Publishes:   /diagnostics (diagnostic_msgs/DiagnosticArray)

Parameters (ROS names; defaults as in share/sginit_ros/config/params.yaml):
{params}

Examples:
  ros2 run sginit_ros vo_node --ros-args --params-file config/params.yaml
  ros2 run sginit_ros vo_node --ros-args -p input.image_topic:=/cam/image_raw
"""

WAIT_WARN_PERIOD_S = 5.0


def usage() -> str:
    rows = "\n".join(f"  {k:<28} {v!r}" for k, v in flatten(SginitConfig()).items())
    return USAGE.format(params=rows)


def _make_node_class():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    from sginit_ros.data.frame import DataError
    from sginit_ros.ros.convert import camera_info_to_K, image_from_msg
    from sginit_ros.ros.params import declare_config

    class VoNode(Node):
        def __init__(self, **kwargs):
            super().__init__("vo_node", **kwargs)
            self.cfg: SginitConfig = declare_config(self)
            self.counts = {"images": 0, "waiting_for_camera_info": 0, "malformed": 0, "frames": 0}
            self.K = None
            self.info_size = None
            self._last_wait_warn = 0.0
            c = self.cfg.input
            msg_type = CompressedImage if c.compressed else Image
            self.create_subscription(msg_type, c.image_topic, self._on_image, qos_profile_sensor_data)
            self.create_subscription(CameraInfo, c.camera_info_topic, self._on_camera_info, 10)
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
            self.create_timer(1.0, self._publish_diagnostics)
            self._DataError = DataError
            self.get_logger().info(f"listening on {c.image_topic} and {c.camera_info_topic}")

        def _on_camera_info(self, msg: CameraInfo) -> None:
            try:
                self.K, self.info_size = camera_info_to_K(msg)
            except self._DataError as exc:
                self.counts["malformed"] += 1
                self.get_logger().warning(f"skipping camera_info: {exc}")

        def _on_image(self, msg) -> None:
            self.counts["images"] += 1
            if self.K is None:
                self.counts["waiting_for_camera_info"] += 1
                now = time.monotonic()
                if now - self._last_wait_warn > WAIT_WARN_PERIOD_S:
                    self._last_wait_warn = now
                    self.get_logger().warning(
                        f"no camera_info yet on {self.cfg.input.camera_info_topic}; dropping images from "
                        f"{self.cfg.input.image_topic} ({self.counts['waiting_for_camera_info']} so far)")
                return
            try:
                image = image_from_msg(msg)
            except self._DataError as exc:
                self.counts["malformed"] += 1
                self.get_logger().warning(f"skipping malformed image ({self.counts['malformed']} so far): {exc}")
                return
            self._on_frame(image, msg.header)

        def _on_frame(self, image, header) -> None:
            self.counts["frames"] += 1

        def _publish_diagnostics(self) -> None:
            status = DiagnosticStatus(name="sginit_ros: vo_node", hardware_id="camera")
            status.level = DiagnosticStatus.OK if self.K is not None else DiagnosticStatus.WARN
            status.message = "receiving" if self.K is not None else "waiting for camera_info"
            status.values = [KeyValue(key=k, value=str(v)) for k, v in self.counts.items()]
            arr = DiagnosticArray(status=[status])
            arr.header.stamp = self.get_clock().now().to_msg()
            self.diag_pub.publish(arr)

    return VoNode


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    user_args = argv[1:]
    ros_start = user_args.index("--ros-args") if "--ros-args" in user_args else len(user_args)
    if any(a in ("-h", "--help") for a in user_args[:ros_start]):
        print(usage())
        return 0
    if user_args[:ros_start]:
        print(f"vo_node: error: unrecognized arguments: {' '.join(user_args[:ros_start])} "
              "(parameters go after --ros-args; see --help)", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=argv)
    node = None
    try:
        node = _make_node_class()()
        rclpy.spin(node)
    except ConfigError as exc:
        print(f"vo_node: error: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
