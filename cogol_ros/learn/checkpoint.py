"""Self-describing checkpoints: one safetensors file holding the tensors and, in its header, JSON metadata.

Why one file: a checkpoint is copied to robots and between machines; weights and the description that
makes them usable (dimensions, layouts, config, versions) must not drift apart. safetensors never
unpickles, so loading a file from elsewhere cannot execute code (unlike `torch.load`).
Writes go to a temporary file in the same folder, are fsynced, then renamed: a crash mid-write leaves
the previous checkpoint intact.

Two kinds: a *policy* file holds only what acting needs (observation normaliser, actor, action bounds,
VAE) and the agent's input layout (`cogol_ros.learn.agent_input.AgentInput`) in its header; a *resume* file
holds the whole training state (critics, optimiser moments, replay buffer, generators) in named groups.
Both are one seed's, whatever number of seeds trained together: a model with a seed axis writes each seed's
part as that seed's own (`SeedSlot`, `seed_adam_state`), and a set of runs trained together writes its resume
files so that a kill leaves them at one common step (`NEXT_RESUME`, `consistent_resume_files`).
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from cogol_ros.envs import resolve_meta

FORMAT = "cogol-ros-checkpoint"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: corrupted, of another format or version, or not matching."""


def package_versions() -> dict[str, str]:
    import gymnasium
    import mujoco

    import cogol_ros

    return {"cogol_ros": cogol_ros.__version__, "torch": torch.__version__, "numpy": np.__version__,
            "mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__}


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` so that readers see either the old or the new file, never a torn one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; a checkpoint is as readable as any file
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save(path: str | os.PathLike, tensors: dict[str, torch.Tensor], meta: dict[str, Any], kind: str) -> None:
    """Save tensors with JSON-serialisable `meta`; `kind` (e.g. "policy", "resume") is checked on load."""
    clean = {k: v.detach().to("cpu").contiguous() for k, v in tensors.items()}
    header = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "kind": kind,
              "meta": json.dumps(meta, sort_keys=True, default=_json_default)}
    atomic_write_bytes(path, st_save(clean, metadata=header))


def load(path: str | os.PathLike, kind: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Load and validate a checkpoint; raises CheckpointError with the path and the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    data = path.read_bytes()
    try:
        tensors = st_load(data)
        header = _read_header(data)
    except (SafetensorError, ValueError, json.JSONDecodeError, OverflowError) as e:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint (corrupted or truncated?): {e}") from e
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file (format={header.get('format')!r})")
    if header.get("format_version") != str(FORMAT_VERSION):
        raise CheckpointError(f"{path}: checkpoint format version {header.get('format_version')} is not supported "
                              f"by this cogol_ros (expects {FORMAT_VERSION})")
    if header.get("kind") != kind:
        raise CheckpointError(f"{path}: is a {header.get('kind')!r} checkpoint, expected {kind!r}")
    try:
        meta = json.loads(header["meta"])
    except (KeyError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path}: metadata is missing or not JSON: {e}") from e
    for name, t in tensors.items():
        if t.is_floating_point() and not torch.isfinite(t).all():
            raise CheckpointError(f"{path}: tensor {name!r} holds NaN or Inf")
    return tensors, resolve_meta(meta) if isinstance(meta, dict) else meta  # a file of before: model=lost_sales


def save_groups(path: str | os.PathLike, groups: dict[str, dict[str, torch.Tensor]], meta: dict[str, Any],
                kind: str) -> None:
    """Save named groups of tensors ("sac", "buffer", ...) flattened as "group.key"."""
    flat = {}
    for group, tensors in groups.items():
        if "." in group:
            raise ValueError(f"group name {group!r} must not contain '.'")
        flat.update({f"{group}.{k}": v for k, v in tensors.items()})
    save(path, flat, dict(meta, groups=sorted(groups)), kind)


def load_groups(path: str | os.PathLike, kind: str) -> tuple[dict[str, dict[str, torch.Tensor]], dict[str, Any]]:
    """The groups `save_groups` wrote; a group the header names but the file lacks is a CheckpointError."""
    tensors, meta = load(path, kind)
    names = meta.get("groups")
    if not isinstance(names, list):
        raise CheckpointError(f"{path}: a {kind} checkpoint without its group list (written by an older cogol_ros?)")
    groups: dict[str, dict[str, torch.Tensor]] = {g: {} for g in names}
    for key, t in tensors.items():
        group, _, rest = key.partition(".")
        if group not in groups or not rest:
            raise CheckpointError(f"{path}: tensor {key!r} belongs to no group of {names}")
        groups[group][rest] = t
    return groups, meta


def save_resume(path: str | os.PathLike, groups: dict[str, dict[str, torch.Tensor]], meta: dict[str, Any]) -> None:
    """The whole training state of a run (see `Trainer.save_resume`)."""
    save_groups(path, groups, meta, kind="resume")


def load_resume(path: str | os.PathLike) -> tuple[dict[str, dict[str, torch.Tensor]], dict[str, Any]]:
    return load_groups(path, kind="resume")


class SeedSlot(NamedTuple):
    """A parameter stacked over seeds (the seed axis leading, seed-major), named and shaped as one seed's own."""

    name: str
    param: torch.Tensor
    shape: tuple[int, ...]

    def of(self, tensor: torch.Tensor, s: int) -> torch.Tensor:
        """Seed s's part of `tensor` (the parameter or a tensor of its shape, e.g. an Adam moment)."""
        return tensor.reshape(-1, math.prod(self.shape))[s].reshape(self.shape)


def seed_adam_state(optimizer: torch.optim.Optimizer, slots: Sequence[SeedSlot], s: int) -> dict[str, torch.Tensor]:
    """Seed s's Adam moments and step count, as one seed's own Adam would hold them, as flat tensors
    "optim.<name>.<field>" (resume files). Parameters not stepped yet get zeros, so the key set never
    depends on progress (Adam is per parameter, so the seed's slice of a stacked Adam is its own Adam)."""
    d: dict[str, torch.Tensor] = {}
    for slot in slots:
        st = optimizer.state.get(slot.param, {})
        d[f"optim.{slot.name}.step"] = torch.as_tensor(st.get("step", torch.zeros(())), dtype=torch.float32).reshape(())
        for field in ("exp_avg", "exp_avg_sq"):
            d[f"optim.{slot.name}.{field}"] = slot.of(st[field], s) if field in st else torch.zeros(slot.shape)
    return {k: v.detach().cpu().clone().contiguous() for k, v in d.items()}


def load_seed_adam_state(optimizer: torch.optim.Optimizer, slots: Sequence[SeedSlot],
                         states: Sequence[dict[str, torch.Tensor]]) -> None:
    """Restore what `seed_adam_state` saved, one dict per seed in seed order, into the stacked Adam; the
    seeds must be at the same step (they are updated together)."""
    for slot in slots:
        steps = {float(d[f"optim.{slot.name}.step"]) for d in states}
        if len(steps) != 1:
            raise ValueError(f"optim.{slot.name}: the seeds' Adam states are at different steps {sorted(steps)}")
        p = slot.param
        optimizer.state.pop(p, None)
        if steps == {0.0}:  # never stepped: Adam starts it as it would a fresh parameter
            continue
        moments = {f: torch.stack([d[f"optim.{slot.name}.{f}"].reshape(-1) for d in states]).reshape(p.shape)
                   for f in ("exp_avg", "exp_avg_sq")}
        optimizer.state[p] = {"step": torch.tensor(steps.pop(), dtype=torch.float32, device=p.device),
                              **{f: m.to(device=p.device, dtype=p.dtype).clone() for f, m in moments.items()}}


NEXT_RESUME = "resume.next.safetensors"
"""A run's resume file of the checkpoint being written (renamed to resume.safetensors once every seed's is)."""


def consistent_resume_files(out_dirs: Sequence[str | os.PathLike]) -> int:
    """Leave every run's resume.safetensors at one common step after a kill while a set of runs trained
    together wrote its checkpoints: the latest step that every run has a file for (its resume file or a
    complete NEXT_RESUME); returns it."""
    steps: list[dict[int, Path]] = []
    for d in map(Path, out_dirs):
        have = {}
        for path in (d / "resume.safetensors", d / NEXT_RESUME):
            if path.exists():
                try:
                    have[int(load_resume(path)[1]["steps"])] = path
                except CheckpointError:
                    if path.name != NEXT_RESUME:  # a torn NEXT_RESUME is the one being written; skip it
                        raise
        if not have:
            raise FileNotFoundError(f"{d}: no resume file to continue from")
        steps.append(have)
    common = set.intersection(*(set(h) for h in steps))
    if not common:
        raise ValueError(f"resume: the runs in {[str(d) for d in out_dirs]} have no checkpoint at a common step "
                         f"({[sorted(h) for h in steps]})")
    step = max(common)
    for d, have in zip(map(Path, out_dirs), steps):
        if have[step].name == NEXT_RESUME:
            os.replace(have[step], d / "resume.safetensors")
        elif (d / NEXT_RESUME).exists():
            (d / NEXT_RESUME).unlink()
    return step


def _read_header(data: bytes) -> dict[str, str]:
    if len(data) < 8:
        raise ValueError("file shorter than a safetensors header")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8:
        raise ValueError("header length exceeds file size")
    return json.loads(data[8:8 + n]).get("__metadata__", {}) or {}


def check_shapes(path: str | os.PathLike, tensors: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]) -> None:
    """Clear error for missing/unexpected tensors or shape mismatches against a freshly built model."""
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{path}: tensors do not match the model: missing {missing[:5]}, unexpected {extra[:5]}")
    for k, v in expected.items():
        if tuple(tensors[k].shape) != tuple(v.shape):
            raise CheckpointError(f"{path}: tensor {k!r} has shape {tuple(tensors[k].shape)}, "
                                  f"the model expects {tuple(v.shape)}")


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
