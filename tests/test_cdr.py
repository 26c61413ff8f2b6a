"""The raw bytes the nodes publish and read (node_runtime.cdr) are rclpy's own serialization of the same
messages, both ways; what the fast path cannot read exactly it leaves to the message path (None)."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Header

from node_runtime.cdr import JointStateCodec, Stamped, float64_array

CASES = [  # names, frame_id, position, velocity, effort: every padding the strings and sequences can need
    (["robot"], "ep0.923d0ee", [0.25], [-1.5], []),
    (["target_cos", "target_sin"], "ep12.a", [0.6, 0.8], [], []),
    (["robot"], "", [], [], [0.125]),
    (["a", "bb", "ccc", "dddd"], "ep1.abc", [1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0], []),
    (["b.mean0", "b.mean1", "b.var0", "b.var1"], "ep3.zz|safe:timeout", [0.1, -0.2, 1e-3, 2.0], [], []),
]


def message(names, frame_id, position, velocity, effort, stamp=(1798175551, 949852872)):
    return JointState(header=Header(stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id=frame_id), name=names,
                      position=position, velocity=velocity, effort=effort)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{len(c[0])}names-{len(c[1])}tag")
def test_pack_reads_back_as_the_same_message_and_unpack_reads_rclpys_bytes(case):
    names, tag, pos, vel, eff = case
    stamp = 1798175551 * 1_000_000_000 + 949852872
    packed = JointStateCodec(names).pack(stamp, tag, pos, vel, eff)
    assert deserialize_message(packed, JointState) == message(*case)
    view = JointStateCodec(names).unpack(serialize_message(message(*case)))
    assert view is not None and view.header == Stamped(stamp, tag)
    for got, want in zip((view.position, view.velocity, view.effort), (pos, vel, eff)):
        assert got.tolist() == want


def test_unpack_leaves_what_it_cannot_read_exactly_to_the_message_path():
    codec = JointStateCodec(["a", "b"])
    assert codec.unpack(serialize_message(message(["b", "a"], "t", [1.0, 2.0], [], []))) is None  # other order
    assert codec.unpack(serialize_message(message(["a", "c"], "t", [1.0, 2.0], [], []))) is None  # a stranger
    assert codec.unpack(serialize_message(message(["a", "b"], "t", [1.0], [], []))) is None  # another length
    assert codec.unpack(serialize_message(message(["a", "b", "c"], "t", [1.0, 2.0, 3.0], [], []))) is None
    good = serialize_message(message(["a", "b"], "t", [1.0, 2.0], [], []))
    assert codec.unpack(b"\x00\x00" + good[2:]) is None  # big-endian CDR
    assert codec.unpack(good[:20]) is None and codec.unpack(b"") is None  # truncated
    nan = codec.unpack(serialize_message(message(["a", "b"], "t", [np.nan, 2.0], [], [])))
    assert nan is not None and np.isnan(nan.position[0])  # read as it is: the contract's checks reject it


@pytest.mark.parametrize("data", [[], [0.5], [1.0, -2.0, 3.5]])
def test_float64_array_is_rclpys_float64multiarray(data):
    assert deserialize_message(float64_array(data), Float64MultiArray) == Float64MultiArray(data=data)


def test_a_writers_padding_bytes_are_not_read():
    """A writer's padding holds whatever its buffer held (rclpy's does): the fast path reads the same either way."""
    codec = JointStateCodec(["a", "bb", "ccc"])
    packed = bytearray(codec.pack(5_000_000_007, "ep0.ab", [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]))
    clean = codec.unpack(bytes(packed))
    for i in (23, 34, 35, 43, 56, 59):  # frame_id's padding, between the names, before the position's doubles
        assert packed[i] == 0
        packed[i] = 0xAB
    dirty = codec.unpack(bytes(packed) + b"\xcd" * 8)  # and bytes after the message (rclpy's buffer has some)
    assert dirty is not None and dirty.header == clean.header == Stamped(5_000_000_007, "ep0.ab")
    assert dirty.position.tolist() == [1.0, 2.0, 3.0] and dirty.velocity.tolist() == [4.0, 5.0, 6.0]
