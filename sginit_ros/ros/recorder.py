"""`record_out`: the node's outputs (and copied ground truth) into a new MCAP
rosbag2, written from rclpy messages serialised to CDR."""
from __future__ import annotations

import threading
from pathlib import Path

from sginit_ros.data.frame import DataError


def _ros_type_name(msg) -> str:
    """'nav_msgs/msg/Odometry' from an rclpy message instance."""
    module = type(msg).__module__.split(".")  # e.g. nav_msgs.msg._odometry
    return f"{module[0]}/msg/{type(msg).__name__}"


class OutputBag:
    def __init__(self, path: str | Path):
        from rosbags.rosbag2 import StoragePlugin, Writer

        from sginit_ros.data.ros_types import typestore

        self.path = Path(path)
        if self.path.exists():
            raise DataError(f"record_out {self.path} already exists; choose a new path (bags are never overwritten)")
        self._typestore = typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self._closed = False

    def _connection(self, topic: str, msgtype: str):
        con = self._connections.get(topic)
        if con is None:
            con = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
            self._connections[topic] = con
            self.counts[topic] = 0
        return con

    def write(self, topic: str, msg, stamp_ns: int) -> None:
        from rclpy.serialization import serialize_message

        self.write_raw(topic, _ros_type_name(msg), serialize_message(msg), stamp_ns)

    def write_raw(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._connection(topic, msgtype), int(stamp_ns), bytes(data))
            self.counts[topic] += 1

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._writer.close()
