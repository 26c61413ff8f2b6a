"""A config dataclass as JSON and back.

Configs keep their ranges as tuples (frozen, hashable); JSON has only lists. Checkpoints, protocols and rule
files store a config as `to_json(cfg)`, and `from_json(Cls, value)` turns the lists back into tuples, so a config
read from a file is equal to the one that was written.
"""
from __future__ import annotations

from dataclasses import asdict
from typing import Any, TypeVar

T = TypeVar("T")


def to_json(cfg: Any) -> dict[str, Any]:
    """The fields of dataclass instance `cfg`, each tuple a list."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(cfg).items()}


def from_json(cls: type[T], value: "T | dict[str, Any]") -> T:
    """`value` itself where it is a `cls` already, else `cls` built from its dict with each list a tuple."""
    if isinstance(value, cls):
        return value
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in dict(value).items()})
