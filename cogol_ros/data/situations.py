"""Offline situation data: sequences c_1:T of a situation process, in memory.

This is what COGOL's off-dynamics step consumes: situation histories of the target deployment, recorded
without an agent (a demand history, a target tracker's log) or generated from an environment's situation
process. Every sequence has the same length T so a batch is one (M, T, dc) array; a log with episodes of
different lengths is rejected where it is read, never padded or cut silently.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from cogol_ros.envs import get_spec, situation_process

RESERVED_COLUMNS = ("episode", "step")
"""CSV columns that index the rows; no situation channel may take these names."""
Z_COLUMN = re.compile(r"^z_(\d+)$")
"""CSV columns z_0, z_1, ... carry the latent z of generated data; no channel may match this pattern."""


class SituationDataError(ValueError):
    """Bad situation data in a file: `path` names the file, `row` the 1-based CSV line (None when the
    problem is not tied to a line, e.g. in an .npz file)."""

    def __init__(self, message: str, path: object = None, row: int | None = None):
        self.path = None if path is None else str(path)
        self.row = row
        where = "" if path is None else f"{path}: " + ("" if row is None else f"line {row}: ")
        super().__init__(where + message)


def _check_channel_names(names: Sequence[str]) -> tuple[str, ...]:
    names = tuple(names)
    for name in names:
        if not isinstance(name, str) or not name or name != name.strip():
            raise ValueError(f"channel names must be non-empty strings without surrounding spaces, got {name!r}")
        if name in RESERVED_COLUMNS or Z_COLUMN.match(name):
            raise ValueError(f"channel name {name!r} is reserved for the CSV index and z columns")
    duplicates = sorted({n for n in names if names.count(n) > 1})
    if duplicates:
        raise ValueError(f"channel names must be unique, repeated: {', '.join(duplicates)}")
    return names


def _frozen_array(x: object, what: str) -> np.ndarray:
    try:
        a = np.array(x, dtype=np.float64)  # a copy: the caller's array may change, ours may not
    except (TypeError, ValueError) as e:
        raise ValueError(f"{what} must be numeric: {e}") from None
    a.setflags(write=False)
    return a


def first_nonfinite(a: np.ndarray) -> tuple[int, ...] | None:
    """Index of the first NaN or Inf in `a` (C order), None if all are finite."""
    bad = np.argwhere(~np.isfinite(a))
    return None if len(bad) == 0 else tuple(int(i) for i in bad[0])


@dataclass(frozen=True, eq=False)
class SituationData:
    """M situation sequences of equal length T over dc named channels; arrays are read-only copies.

    Equality (`==`) is exact: same channels, env, z and bit-equal values.
    """

    sequences: np.ndarray
    """(M, T, dc) float64: sequence i, step t, channel k; finite."""
    channel_names: tuple[str, ...]
    """dc names in channel order (an env's `CSMDPSpec.situation_names`)."""
    z: np.ndarray | None = None
    """(M, dz) latent z that generated each sequence; None for real logs, where it is unknown."""
    env: str | None = None
    """Short environment name ("tracking"), None when the data belongs to no registered env."""

    def __post_init__(self):
        seq = _frozen_array(self.sequences, "sequences")
        if seq.ndim != 3 or 0 in seq.shape:
            raise ValueError(f"sequences must be a non-empty (M, T, dc) array, got shape {seq.shape}")
        bad = first_nonfinite(seq)
        if bad is not None:
            raise ValueError(f"sequences must be finite: sequence {bad[0]}, step {bad[1]}, channel {bad[2]} "
                             f"is {seq[bad]}")
        names = _check_channel_names(self.channel_names)
        if len(names) != seq.shape[2]:
            raise ValueError(f"{len(names)} channel names for {seq.shape[2]} channels")
        z = None
        if self.z is not None:
            z = _frozen_array(self.z, "z")
            if z.ndim != 2 or z.shape[0] != seq.shape[0] or z.shape[1] == 0:
                raise ValueError(f"z must be ({seq.shape[0]}, dz), one row per sequence, got shape {z.shape}")
            bad = first_nonfinite(z)
            if bad is not None:
                raise ValueError(f"z must be finite: row {bad[0]} is {z[bad[0]]}")
        if self.env is not None and (not isinstance(self.env, str) or not self.env.strip()):
            raise ValueError(f"env must be None or a non-empty name, got {self.env!r}")
        object.__setattr__(self, "sequences", seq)
        object.__setattr__(self, "channel_names", names)
        object.__setattr__(self, "z", z)

    @property
    def num_sequences(self) -> int:
        """M."""
        return self.sequences.shape[0]

    @property
    def length(self) -> int:
        """T, the steps per sequence."""
        return self.sequences.shape[1]

    @property
    def dim(self) -> int:
        """dc, the situation channels."""
        return self.sequences.shape[2]

    def __len__(self) -> int:
        return self.num_sequences

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SituationData):
            return NotImplemented
        same_z = (self.z is None and other.z is None) or (
            self.z is not None and other.z is not None and np.array_equal(self.z, other.z))
        return (self.channel_names == other.channel_names and self.env == other.env and same_z
                and np.array_equal(self.sequences, other.sequences))

    __hash__ = None  # __eq__ compares array values, so identity hashing would break the hash contract

    def subset(self, indices: Sequence[int] | np.ndarray) -> SituationData:
        """The sequences at `indices` (with their z), e.g. a validation split drawn by the caller's rng."""
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"indices must be a non-empty 1-D integer array, got {idx!r}")
        if idx.min() < -self.num_sequences or idx.max() >= self.num_sequences:
            raise ValueError(f"indices out of range for {self.num_sequences} sequences: {idx.min()}..{idx.max()}")
        return SituationData(self.sequences[idx], self.channel_names,
                             None if self.z is None else self.z[idx], self.env)


def concat(parts: Sequence[SituationData]) -> SituationData:
    """Sequences of several data sets with the same channels, length and env, in order.

    z is kept if every part has it; mixing real logs (z unknown) and generated data gives z=None.
    """
    parts = list(parts)
    if not parts:
        raise ValueError("concat needs at least one SituationData")
    first = parts[0]
    for i, p in enumerate(parts[1:], 1):
        if p.channel_names != first.channel_names or p.length != first.length or p.env != first.env:
            raise ValueError(f"part {i} ({p.env}, T={p.length}, channels {p.channel_names}) does not match part 0 "
                             f"({first.env}, T={first.length}, channels {first.channel_names})")
    z = None
    if all(p.z is not None for p in parts):
        if len({p.z.shape[1] for p in parts}) != 1:
            raise ValueError(f"parts have z of different widths: {[p.z.shape[1] for p in parts]}")
        z = np.concatenate([p.z for p in parts])
    return SituationData(np.concatenate([p.sequences for p in parts]), first.channel_names, z, first.env)


def generate(env_name: str, z: str | np.ndarray | Sequence[Sequence[float]], num_per_z: int = 1,
             length: int | None = None, seed: int | np.random.Generator = 0, **env_kwargs) -> SituationData:
    """Sequences c_1:T of an environment's situation process for each row of z, without any agent.

    `z` is a (K, dz) array or the name of one of the env's z sets ("train", "test", ...). The result has
    K * num_per_z sequences: num_per_z for z row 0, then for row 1, and so on, all drawn by one call of
    `process.sample` on the repeated z with the generator of `seed` (same seed, same data). `length`
    defaults to the env's episode length. `env_kwargs` go to the env constructor and spec.
    """
    spec = get_spec(env_name, **env_kwargs)
    z_rows = spec.z_set(z) if isinstance(z, str) else np.asarray(z, dtype=np.float64)
    if z_rows.ndim != 2 or z_rows.shape[0] == 0 or z_rows.shape[1] != spec.z_dim or not np.all(np.isfinite(z_rows)):
        raise ValueError(f"{env_name}: z must be a non-empty finite (K, {spec.z_dim}) array "
                         f"({', '.join(spec.z_names)}) or a z-set name {sorted(spec.z_sets)}, got shape {z_rows.shape}")
    if isinstance(num_per_z, bool) or not isinstance(num_per_z, (int, np.integer)) or num_per_z < 1:
        raise ValueError(f"num_per_z must be a positive integer, got {num_per_z!r}")
    length = spec.episode_length if length is None else length
    if isinstance(length, bool) or not isinstance(length, (int, np.integer)) or length < 1:
        raise ValueError(f"length must be a positive integer, got {length!r}")
    process = situation_process(env_name, **env_kwargs)
    if tuple(process.names) != spec.situation_names:
        raise ValueError(f"{env_name}: process channels {process.names} differ from the spec's {spec.situation_names}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    z_all = np.repeat(z_rows, num_per_z, axis=0)
    return SituationData(process.sample(z_all, int(length), rng), spec.situation_names, z_all, env_name)
