"""What an algorithm's agent sees: one table of algorithms and one layout of the flat input vector.

Every reader of "which parts does this agent's input have, in which order, and what does the algorithm
train on" asks this module: the trainer (building inputs, relabelling), `Policy` (checking and assembling
inputs), the nodes (which topics to pair), `cogol up` and the CLI (choices). The layout is saved in the
checkpoint header (`AgentInput.to_dict`) and read back from there as the authority, so a checkpoint
says by itself what it needs. A new algorithm is one entry in `ALGORITHMS`.

| algo              | input        | VAE | offline test data | relabelling | trains on | deployable |
|-------------------|--------------|-----|-------------------|-------------|-----------|------------|
| `cogol`           | (s, c, b)    | yes | yes               | yes         | train z   | yes        |
| `cogol-no-offdyn` | (s, c, b)    | yes | no                | no          | train z   | yes        |
| `situational`     | (s, c)       | no  | no                | no          | train z   | yes        |
| `oracle`          | (s, c, z)    | no  | no                | no          | test z    | no (needs the true z) |
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping

import numpy as np

PART_PREFIX = {"state": "s", "situation": "c", "belief": "b", "z": "z"}
"""The parts an input can have, in the order they are concatenated, with the prefix of their channel names."""


@dataclass(frozen=True)
class Algorithm:
    """One trainable algorithm: the parts of its agent's input and what its training uses."""

    name: str
    parts: tuple[str, ...]
    """Input parts in order (keys of PART_PREFIX)."""
    offline_data: bool = False
    """Its VAE trains on offline situation sequences of the test environments (off-dynamics learning)."""
    relabel: bool = False
    """Every online tuple is stored a second time relabelled for the test dynamics (Algorithm 1)."""
    z_set: str = "train"
    """The environments it acts in while training."""
    summary: str = ""

    @property
    def uses_vae(self) -> bool:
        return "belief" in self.parts

    @property
    def uses_z(self) -> bool:
        return "z" in self.parts

    @property
    def deployable(self) -> bool:
        """A node can run it: every input part comes from a topic (z never does)."""
        return not self.uses_z


ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("cogol", ("state", "situation", "belief"), offline_data=True, relabel=True,
              summary="COGOL: belief-conditioned SAC, VAE on offline test sequences, relabelled tuples"),
    Algorithm("cogol-no-offdyn", ("state", "situation", "belief"),
              summary="context-aware generalization only: VAE on training-environment sequences"),
    Algorithm("situational", ("state", "situation"), summary="Situational RL: SAC on (s, c), no context"),
    Algorithm("oracle", ("state", "situation", "z"), z_set="test",
              summary="trained on the test environments and told z (an upper reference)"),
)}


def algorithm(name: str) -> Algorithm:
    """The table entry of `name`, or a ValueError listing the choices."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algo {name!r}; choose one of {', '.join(ALGORITHMS)}") from None


def belief_channel_names(belief_dim: int) -> tuple[str, ...]:
    """The belief's channels: the posterior mean then the variance of each latent dimension."""
    if belief_dim % 2:
        raise ValueError(f"belief_dim must be even (mean and variance), got {belief_dim}")
    half = belief_dim // 2
    return tuple(f"mean{i}" for i in range(half)) + tuple(f"var{i}" for i in range(half))


@dataclass(frozen=True)
class Part:
    """One part of the input: its channel names and where it sits in the flat vector."""

    name: str
    channels: tuple[str, ...]
    start: int

    @property
    def stop(self) -> int:
        return self.start + len(self.channels)

    @property
    def dim(self) -> int:
        return len(self.channels)

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)


@dataclass(frozen=True)
class AgentInput:
    """The flat input layout of one algorithm on one env: parts in order, channel names, slices."""

    algo: str
    parts: tuple[Part, ...]

    @classmethod
    def build(cls, algo: str, state_names, situation_names, z_names=(), belief_dim: int = 0) -> "AgentInput":
        """The layout of `algo` for an env with these channel names (belief_dim: 2 x latent dim)."""
        spec = algorithm(algo)
        channels = {"state": tuple(state_names), "situation": tuple(situation_names), "z": tuple(z_names),
                    "belief": belief_channel_names(belief_dim)}
        if spec.uses_vae and belief_dim < 2:
            raise ValueError(f"{algo}: a belief needs belief_dim >= 2, got {belief_dim}")
        parts, start = [], 0
        for name in spec.parts:
            parts.append(Part(name, channels[name], start))
            start += len(channels[name])
        return cls(algo, tuple(parts))

    @classmethod
    def for_spec(cls, algo: str, spec, belief_dim: int = 0) -> "AgentInput":
        """The layout from an env spec (`cogol_ros.envs.get_spec`)."""
        return cls.build(algo, spec.state_names, spec.situation_names, spec.z_names, belief_dim)

    # -- what it is ------------------------------------------------------------------------------
    @property
    def algorithm(self) -> Algorithm:
        return algorithm(self.algo)

    @cached_property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    @cached_property
    def _dims(self) -> dict[str, int]:
        return {p.name: p.dim for p in self.parts}

    def has(self, name: str) -> bool:
        return name in self._dims

    def part(self, name: str) -> Part:
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(f"{self.algo}'s input has no {name!r} part (it has {', '.join(self.part_names)})")

    def dim_of(self, name: str) -> int:
        """Channels of part `name`; 0 where the input has no such part."""
        return self._dims.get(name, 0)

    @property
    def dim(self) -> int:
        return self.parts[-1].stop if self.parts else 0

    @property
    def names(self) -> list[str]:
        """Flat channel names in order, prefixed by part ("s.angle", "c.target_cos", "b.mean0", "z.speed")."""
        return [f"{PART_PREFIX[p.name]}.{ch}" for p in self.parts for ch in p.channels]

    @property
    def uses_belief(self) -> bool:
        return self.has("belief")

    @property
    def uses_z(self) -> bool:
        return self.has("z")

    @property
    def deployable(self) -> bool:
        return self.algorithm.deployable

    @property
    def topics(self) -> tuple[str, ...]:
        """The parts a deployed agent receives as topics (all of them, for a deployable algorithm)."""
        return tuple(n for n in self.part_names if n != "z")

    # -- vectors ---------------------------------------------------------------------------------
    def assemble(self, parts: Mapping[str, Any]) -> np.ndarray:
        """The flat input (N, dim) from a batch of each part (N, part dim); a missing or extra part, a
        wrong width or a mismatched batch is a ValueError naming the part."""
        extra = sorted(set(parts) - set(self.part_names))
        if extra:
            raise ValueError(f"{self.algo}'s input has no {', '.join(extra)} part")
        arrays, n = [], None
        for p in self.parts:
            if parts.get(p.name) is None:
                raise ValueError(f"{self.algo} needs the {p.name} part ({p.dim} channels)")
            a = np.asarray(parts[p.name], dtype=np.float64)
            if a.ndim == 1:
                a = a[None]
            if a.ndim != 2 or a.shape[1] != p.dim or (n is not None and a.shape[0] != n):
                raise ValueError(f"{p.name} must have {p.dim} channels"
                                 f"{'' if n is None else f' for {n} streams'}, got shape {np.shape(parts[p.name])}")
            n = a.shape[0]
            arrays.append(a)
        return np.concatenate(arrays, axis=1)

    def split(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The parts of flat inputs x (N, dim), as views."""
        x = np.asarray(x)
        if x.shape[-1] != self.dim:
            raise ValueError(f"expected inputs with {self.dim} channels, got shape {x.shape}")
        return {p.name: x[..., p.slice] for p in self.parts}

    def replace(self, x: np.ndarray, **parts: np.ndarray) -> np.ndarray:
        """A copy of flat inputs x (N, dim) with the named parts replaced (relabelling swaps c and b)."""
        out = np.array(x, dtype=np.float64, copy=True)
        for name, value in parts.items():
            out[:, self.part(name).slice] = value
        return out

    # -- checkpoint header -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"algo": self.algo, "parts": [{"name": p.name, "channels": list(p.channels)} for p in self.parts]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AgentInput":
        """Read a saved layout back, checking it against the algorithm's table entry."""
        try:
            algo, saved = d["algo"], d["parts"]
            parts, start = [], 0
            for p in saved:
                parts.append(Part(str(p["name"]), tuple(str(c) for c in p["channels"]), start))
                start += len(p["channels"])
        except (KeyError, TypeError) as e:
            raise ValueError(f"agent input layout is malformed: {e!r}") from None
        layout = cls(algo, tuple(parts))
        if layout.part_names != algorithm(algo).parts:
            raise ValueError(f"agent input layout has parts {layout.part_names}; {algo} takes {algorithm(algo).parts}")
        return layout

    @classmethod
    def from_meta(cls, meta: Mapping[str, Any]) -> "AgentInput":
        """The layout of a checkpoint's metadata: its `agent_input`, or (checkpoints written before it
        existed) rebuilt from the saved names and checked against the saved flat `obs_layout`."""
        if "agent_input" in meta:
            return cls.from_dict(meta["agent_input"])
        layout = cls.build(meta["algo"], meta["state_names"], meta["situation_names"], meta.get("z_names", ()),
                           int(meta.get("belief_dim", 0)))
        if "obs_layout" in meta and list(meta["obs_layout"]) != layout.names:
            raise ValueError(f"saved obs_layout {meta['obs_layout']} does not match {meta['algo']}'s "
                             f"layout {layout.names}")
        return layout
