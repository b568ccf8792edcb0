"""A second process for the DDS tests: publishes std_msgs/String until killed (bounded to 60 s)."""
import sys
import time

import rclpy
from std_msgs.msg import String


def main():
    topic = sys.argv[1]
    rclpy.init()
    node = rclpy.create_node("sginit_test_talker")
    pub = node.create_publisher(String, topic, 10)
    end = time.monotonic() + 60
    k = 0
    while rclpy.ok() and time.monotonic() < end:
        pub.publish(String(data=f"hello {k}"))
        k += 1
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
