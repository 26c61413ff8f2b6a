"""Waiting, before a node exits, until its subscribers hold what it published last.

A reliable writer's samples that no reader has acknowledged die with its process. Fast DDS readers acknowledge
on the writer's heartbeat (every 3 s by default), and a sample lost on the way is resent only after the next
heartbeat's negative acknowledgement: one round takes up to 3 s, a repair up to two. So the wait has one
deadline for all the node's publishers, long enough for a repair, and it returns at once when all are acked."""
from __future__ import annotations

import time

FLUSH_TIMEOUT = 10.0  # s: two heartbeat rounds and margin for a loaded machine; a healthy flush takes < 3.5 s


def wait_all_acked(publishers: dict, timeout: float = FLUSH_TIMEOUT, clock=time.monotonic) -> list[str]:
    """Block until every publisher in `publishers` ({name: rclpy Publisher}) has its samples acknowledged by
    every matched reliable subscriber, within `timeout` s in all. Returns the names still unacknowledged (the
    caller logs them: what they published last may not have reached every subscriber)."""
    from rclpy.duration import Duration

    deadline, late = clock() + timeout, []
    for name, pub in publishers.items():
        left = max(0.0, deadline - clock())
        if not pub.wait_for_all_acked(Duration(seconds=left)):
            late.append(name)
    return late
