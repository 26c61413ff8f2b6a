"""Shared test set-up: ROS logs go to a temporary folder, torch uses one thread per test process."""
import os
import tempfile

os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="cogol-ros-log-"))

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover - torch is a hard dependency
    pass


import pytest  # noqa: E402


@pytest.fixture
def ros(request):
    """A fresh rclpy Context on the test module's DOMAIN (a random ROS_DOMAIN_ID per module), a
    SingleThreadedExecutor, and `add(node)`; everything is destroyed and shut down afterwards."""
    import random

    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=getattr(request.module, "DOMAIN", random.SystemRandom().randint(1, 101)))
    ex = SingleThreadedExecutor(context=ctx)
    nodes = []

    def add(node):
        nodes.append(node)
        ex.add_node(node)
        return node

    try:
        yield ctx, ex, add
    finally:
        ex.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=ctx)
