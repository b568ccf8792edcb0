"""Subscriber for the cross-host test: counts nav_msgs/Odometry on a topic for at most
SECONDS (or until ENOUGH have come) and prints one JSON line (count, first child_frame_id)."""
import json
import sys
import time

import rclpy
from nav_msgs.msg import Odometry


def main():
    topic, seconds = sys.argv[1], float(sys.argv[2])
    enough = int(sys.argv[3]) if len(sys.argv) > 3 else None
    rclpy.init()
    node = rclpy.create_node("sginit_remote_viewer")
    got = []
    node.create_subscription(Odometry, topic, got.append, 50)
    end = time.monotonic() + seconds
    while time.monotonic() < end and (enough is None or len(got) < enough):
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps({"count": len(got), "child_frame_id": got[0].child_frame_id if got else None}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
