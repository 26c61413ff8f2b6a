"""An ONNX file read from its bytes: protobuf's wire format, without the onnx, protobuf or onnxruntime packages.

Two readers need it: a launcher that reads an export's description (`metadata_props`: none of the 30 MB an
onnxruntime import costs) and the numpy backend (`cogol_ros.learn.numpy_graph`), which reads the whole graph.
A file that is no protobuf message is an `ExportError` naming the file, never an IndexError.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator


class ExportError(ValueError):
    """An export that cannot be used: missing graph, another format, graphs of two checkpoints."""


def varint(data: bytes, i: int, where: str) -> tuple[int, int]:
    """(value, next index) of the base-128 varint at data[i]."""
    out = shift = 0
    while True:
        if i >= len(data) or shift > 63:
            raise ExportError(f"{where}: not a readable ONNX model (a truncated protobuf varint)")
        b = data[i]
        out |= (b & 0x7F) << shift
        i, shift = i + 1, shift + 7
        if not b & 0x80:
            return out, i


def fields(data: bytes, where: str, start: int = 0, end: int | None = None) -> Iterator[tuple[int, int, int | bytes]]:
    """(field number, wire type, value) of a protobuf message: an int (varint), bytes (length-delimited, fixed)."""
    i, end = start, len(data) if end is None else end
    while i < end:
        key, i = varint(data, i, where)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(data, i, where)
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
            value, i = data[i:i + n], i + n
        elif wire == 2:
            n, i = varint(data, i, where)
            value, i = data[i:i + n], i + n
        else:
            raise ExportError(f"{where}: not a readable ONNX model (protobuf wire type {wire})")
        if i > end:
            raise ExportError(f"{where}: not a readable ONNX model (a protobuf field past the end)")
        yield number, wire, value


def signed(v: int) -> int:
    """An int64 field's value (protobuf writes a negative one as its 64-bit two's complement)."""
    return v - (1 << 64) if v >= 1 << 63 else v


def ints(wire: int, value: int | bytes, where: str) -> list[int]:
    """A repeated int64 field's entries: one varint, or a packed run of them."""
    if wire == 0:
        return [signed(value)]
    out, i = [], 0
    while i < len(value):
        v, i = varint(value, i, where)
        out.append(signed(v))
    return out


def props_of(data: bytes, where: str) -> dict[str, str]:
    """The metadata_props of a ModelProto's bytes (field 14, StringStringEntryProto key 1, value 2)."""
    props = {}
    for number, wire, value in fields(data, where):
        if number == 14 and wire == 2:
            entry = {n: v.decode("utf-8", "replace") for n, w, v in fields(value, where) if w == 2}
            props[entry.get(1, "")] = entry.get(2, "")
    return props


def metadata_props(path: str | Path) -> dict[str, str]:
    """The metadata_props of an ONNX file: what a launcher needs of an export (the checkpoint description)."""
    return props_of(Path(path).read_bytes(), str(path))
