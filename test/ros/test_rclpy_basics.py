"""Real rclpy over real DDS: a node's life cycle and traffic between two processes."""
import subprocess
import sys
from pathlib import Path

import pytest

from test.ros.conftest import spin_until

pytestmark = pytest.mark.ros
HELPERS = Path(__file__).parent / "helpers"


def test_node_created_and_destroyed_cleanly(ros_context):
    import rclpy

    node = rclpy.create_node("sginit_lifecycle_probe", context=ros_context)
    assert node.get_name() == "sginit_lifecycle_probe"
    assert "sginit_lifecycle_probe" in node.get_node_names()
    node.destroy_node()
    rclpy.shutdown(context=ros_context)
    assert not ros_context.ok()


def test_message_between_two_processes(ros_context):
    import rclpy
    from std_msgs.msg import String

    topic = "/sginit_test/chatter"
    talker = subprocess.Popen([sys.executable, str(HELPERS / "talker.py"), topic])
    try:
        node = rclpy.create_node("sginit_listener", context=ros_context)
        got = []
        node.create_subscription(String, topic, lambda m: got.append(m.data), 10)
        assert spin_until(node, lambda: len(got) >= 3, timeout=30.0), "no message from the other process"
        assert all(m.startswith("hello ") for m in got)
        node.destroy_node()
    finally:
        talker.terminate()
        talker.wait(timeout=10)
