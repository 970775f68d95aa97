"""Helpers of the bag-tool tests: a private rclpy context on a test's own DDS domain. (A plain
module, not conftest.py: `from conftest import` would find another suite's conftest first.)"""
import contextlib

import pytest


@contextlib.contextmanager
def ros_node(name: str, domain_id: int):
    """An rclpy node in a private context on `domain_id`, spun by the caller's executor."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node(name, context=ctx, enable_rosout=False, start_parameter_services=False)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
