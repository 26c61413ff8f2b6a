"""The contract's float-vector messages as serialized bytes, packed and read once, without Python message objects.

rclpy publishes serialized bytes (`Publisher.publish(bytes)`) and a raw subscription (`create_subscription(...,
raw=True)`) hands over the bytes it took, skipping the conversion between the middleware's message and a Python
one (a `sensor_msgs/JointState` built, its lists filled, converted to C and serialized; or the reverse), which was
the largest cost of a control step after the networks (docs/benchmarks.md). The topics keep their types: these are
the CDR bytes of the same `sensor_msgs/msg/JointState` and `std_msgs/msg/Float64MultiArray` that any ROS node,
`ros2 topic echo` or a bag reads (tests/test_cdr.py checks them against rclpy's own serializer both ways).

The encoding is plain CDR, little endian, as Fast DDS writes it: a 4-byte encapsulation header, then the fields,
each aligned to its size counted from the end of that header; a string is its length with the NUL, its bytes and
the NUL; a sequence its count then its elements (no alignment for an empty one). A channel list is fixed per
topic and layout, so its bytes are made once (`JointStateCodec`) and a message is its stamp, frame_id and values.

Reading takes the fast path only for what it can read exactly: a little-endian message whose names are the
expected ones in the expected order and whose vectors are as long as the names. Anything else (another order, a
stranger's names, another length, big-endian CDR) is `None`, and the node reads it as a message
(`rclpy.serialization.deserialize_message`) through its usual checks, so every rejection keeps its kind.
"""
from __future__ import annotations

import struct
from typing import NamedTuple, Sequence

import numpy as np

NS_PER_S = 1_000_000_000
ENCAPSULATION = b"\x00\x01\x00\x00"
"""CDR, little endian (the options bytes zero), the header Fast DDS writes."""
_HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id's length with its NUL
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_EMPTY = b"\x00\x00\x00\x00"
_NONE = np.empty(0)
_NONE.flags.writeable = False


class Stamped(NamedTuple):
    """A raw message's header: the stamp (integer ns) and frame_id (the episode tag)."""

    stamp: int
    frame_id: str


class JointStateView(NamedTuple):
    """A JointState read from its bytes on the fast path: header and the three vectors in the codec's name order."""

    header: Stamped
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


def _pad(n: int, to: int) -> int:
    """Padding before a field of alignment `to` at payload offset `n`."""
    return -n % to


def _strings(names: Sequence[str]) -> tuple[bytes, tuple[tuple[int, bytes], ...]]:
    """A sequence<string> as CDR from a 4-aligned offset (its padding does not depend on where that is), and its
    parts without the padding, (offset in the block, bytes): what a reader compares, as a writer's padding bytes
    are whatever its buffer held."""
    out = bytearray(_U32.pack(len(names)))
    parts = []
    for i, name in enumerate(names):
        if i:
            out += bytes(_pad(len(out), 4))
        b = name.encode("utf-8")
        parts.append((len(out), _U32.pack(len(b) + 1) + b + b"\x00"))
        out += parts[-1][1]
    return bytes(out), ((0, bytes(out[:4])), *parts)


def _f8(values) -> bytes:
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


class _Shape(NamedTuple):
    """The constant bytes of one message shape (frame_id and vector lengths): all but the stamp and the values."""

    after_stamp: bytes
    """frame_id's length, frame_id, its padding, the names, then the position's padding, count and element padding."""
    between: tuple[bytes, bytes]
    """After position and after velocity: the next sequence's padding, count and element padding."""


class JointStateCodec:
    """One JointState channel list (`names`, in this order): `pack` gives a message's bytes, `unpack` reads them
    back, or None where the bytes are not a little-endian JointState of exactly these names (see the module)."""

    def __init__(self, names: Sequence[str]):
        self.names = tuple(names)
        self._names, self._name_parts = _strings(self.names)
        self._shapes: dict[tuple, _Shape] = {}
        self._checks: dict[int, tuple[tuple[tuple[int, int, bytes], ...], int]] = {}

    # -- writing ---------------------------------------------------------------------------------
    def _shape(self, tag: bytes, counts: tuple[int, int, int]) -> _Shape:
        first = bytearray(_U32.pack(len(tag) + 1) + tag + b"\x00")  # from payload offset 8, after the stamp
        first += bytes(_pad(8 + len(first), 4)) + self._names
        n, segments = 8 + len(first), []
        for count in counts:
            seg = bytearray(bytes(_pad(n, 4)) + _U32.pack(count))
            n += _pad(n, 4) + 4
            if count:
                seg += bytes(_pad(n, 8))
                n += _pad(n, 8) + 8 * count
            segments.append(bytes(seg))
        return _Shape(bytes(first) + segments[0], (segments[1], segments[2]))

    def pack(self, stamp: int, frame_id: str, position=None, velocity=None, effort=None) -> bytes:
        """The CDR bytes of JointState(header(stamp ns, frame_id), name=names, position, velocity, effort)."""
        pos = _f8(position) if position is not None and len(position) else b""
        vel = _f8(velocity) if velocity is not None and len(velocity) else b""
        eff = _f8(effort) if effort is not None and len(effort) else b""
        key = (frame_id, len(pos), len(vel), len(eff))
        shape = self._shapes.get(key)
        if shape is None:
            if len(self._shapes) > 64:  # episode tags change: keep the few in use
                self._shapes.clear()
            shape = self._shapes[key] = self._shape(frame_id.encode("utf-8"),
                                                    (len(pos) // 8, len(vel) // 8, len(eff) // 8))
        sec, nanosec = divmod(int(stamp), NS_PER_S)
        b1, b2 = shape.between
        return b"".join((ENCAPSULATION, _STAMP.pack(sec, nanosec), shape.after_stamp, pos, b1, vel, b2, eff))

    # -- reading ---------------------------------------------------------------------------------
    def _check(self, length: int) -> tuple[tuple[tuple[int, int, bytes], ...], int]:
        """For a frame_id of `length` bytes with its NUL: the name parts at their byte offsets, and the byte offset
        after the names."""
        at = 16 + length
        at += _pad(at - 4, 4)
        return tuple((at + off, at + off + len(part), part) for off, part in self._name_parts), at + len(self._names)

    def unpack(self, data: bytes) -> JointStateView | None:
        """The header and vectors of a message of exactly these names, each vector empty or one value per name;
        None for anything else (the caller reads it as a message)."""
        try:
            if data[:2] != b"\x00\x01":
                return None
            sec, nanosec, length = _HEAD.unpack_from(data, 4)
            if length < 1 or 16 + length > len(data) or data[15 + length] != 0:
                return None
            check = self._checks.get(length)
            if check is None:
                check = self._checks[length] = self._check(length)
            parts, at = check
            for lo, hi, part in parts:
                if data[lo:hi] != part:
                    return None
            frame_id = data[16:15 + length].decode("utf-8")
            n, size, vectors = len(self.names), len(data), []
            for _ in range(3):
                at += -at % 4
                (count,) = _U32.unpack_from(data, at)
                at += 4
                if not count:
                    vectors.append(_NONE)
                    continue
                if count != n:
                    return None
                at += (4 - at) % 8  # 8-aligned from the payload's start, 4 bytes in
                if at + 8 * n > size:
                    return None
                vectors.append(np.frombuffer(data, "<f8", n, at))
                at += 8 * n
        except (struct.error, ValueError, UnicodeDecodeError, IndexError):
            return None
        return JointStateView(Stamped(sec * NS_PER_S + nanosec, frame_id), *vectors)


def _append_doubles(out: bytearray, n: int, values) -> int:
    """Append sequence<double> at payload offset `n`; returns the new offset."""
    data = _f8(values) if values is not None and len(values) else b""
    p = _pad(n, 4)
    out += bytes(p) + _U32.pack(len(data) // 8)
    n += p + 4
    if data:
        p = _pad(n, 8)
        out += bytes(p) + data
        n += p + len(data)
    return n


def float64_array(values) -> bytes:
    """The CDR bytes of std_msgs/Float64MultiArray(data=values) with an empty layout (no dims, data_offset 0)."""
    out = bytearray(ENCAPSULATION)
    out += _EMPTY + _EMPTY  # layout.dim: no dimension; layout.data_offset: 0
    _append_doubles(out, 8, values)
    return bytes(out)
