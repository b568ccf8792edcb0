import pytest


@pytest.fixture
def ros_context():
    """A private rclpy context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    if ctx.ok():
        rclpy.shutdown(context=ctx)


def spin_until(node, predicate, timeout: float, context=None) -> bool:
    import time

    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=context or node.context)
    executor.add_node(node)
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.05)
        return predicate()
    finally:
        executor.remove_node(node)
        executor.shutdown()
