"""Stamps and vectors in message terms, the same in every node.

A stamp is one integer of nanoseconds inside the nodes (the exact pairing key of the contract) and a
`builtin_interfaces/Time` in a header; the arithmetic is `cogol_ros.deploy.contract.stamp_to_ns`/`ns_to_stamp`.
On the control loop's topics the nodes publish and take serialized bytes (`node_runtime.cdr`); `JointStateReader`
reads a raw subscription's bytes the same way whichever path they take.
"""
from __future__ import annotations

import array
import time

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.clock import ClockType
from std_msgs.msg import Header

from cogol_ros.deploy.contract import ns_to_stamp, stamp_to_ns
from node_runtime.cdr import JointStateCodec, Stamped


def stamp_ns(header) -> int:
    """A header's stamp as integer nanoseconds."""
    return stamp_to_ns(header.stamp.sec, header.stamp.nanosec)


def header(stamp: int, tag: str = "") -> Header:
    """A header with the stamp `stamp` (ns) and frame_id `tag` (the episode tag)."""
    sec, nanosec = ns_to_stamp(stamp)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=tag)


def doubles(a: np.ndarray) -> array.array:
    """A float vector as the array.array('d') a message's float64[] field holds (no per-element checks)."""
    return array.array("d", np.ascontiguousarray(a, dtype=np.float64).tobytes())


class StampClock:
    """Stamps from a node's clock, each strictly after the previous one (stamps pair messages exactly,
    so two steps within one clock tick must still differ)."""

    def __init__(self, clock):
        self._clock = clock
        # a clock that does not say its type (a test's, a user's) is read through its own now()
        self._system = getattr(clock, "clock_type", None) in (ClockType.ROS_TIME, ClockType.SYSTEM_TIME)
        self.last = 0
        """The most recent stamp given (ns); 0 before the first."""

    def now(self) -> int:
        """The clock now, in nanoseconds: the system clock read directly where the node's clock is it (ROS time
        without /clock, what `clock.now()` gives too, at a fraction of its cost: a loop reads it 4 times a step)."""
        if self._system and not (self._clock.clock_type == ClockType.ROS_TIME and self._clock.ros_time_is_active):
            return time.time_ns()
        return self._clock.now().nanoseconds

    def next(self) -> int:
        """The clock now, or one nanosecond after the last stamp if the clock has not moved past it."""
        self.last = max(self.now(), self.last + 1)
        return self.last


class JointStateReader:
    """A raw JointState subscription's bytes as (names, header `Stamped`, position, velocity, effort): straight from
    the bytes when they hold `names` in order (`node_runtime.cdr`), else from the message rclpy deserializes (other
    names, another order: the contract's checks then decide, with the same rejection kinds as on messages)."""

    def __init__(self, names):
        self.codec = JointStateCodec(names)
        self.names = self.codec.names

    def read(self, data: bytes):
        view = self.codec.unpack(data)
        if view is not None:
            return self.names, view.header, view.position, view.velocity, view.effort
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        msg = deserialize_message(data, JointState)
        return (list(msg.name), Stamped(stamp_ns(msg.header), msg.header.frame_id), msg.position, msg.velocity,
                msg.effort)
