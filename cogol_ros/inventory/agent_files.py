"""Agents that keep their own memory of the situations, read from their files: a classical rule file (JSON,
`rules.load_rule`, the seasonal warehouse's rules and the lost-sales CBS) or a hindsight policy checkpoint
(`hindsight_po.HindsightPolicy`, kind "hindsight-policy"; `scaled_hindsight.ScaledHindsightPolicy`; the seasonal
warehouse's `seasonal_hindsight.SeasonalHindsightPolicy`).

Why one reader: the policy node, `cogol up`, the launch file and `cogol eval` run such an agent the same way (on
(state, situation), stepped once per step and reset per episode, no belief node), so each asks `is_agent_file`
which way a path goes and `load_agent_file` for the agent. Telling a checkpoint's kind reads only its
safetensors header, so the launcher decides without importing torch.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cogol_ros.inventory.agent_meta import situational_input, spec_meta  # noqa: F401  (the agents' header)

AGENT_KINDS = ("hindsight-policy", "scaled-hindsight-policy", "seasonal-hindsight-policy")
"""The checkpoint kinds (cogol_ros.learn.checkpoint headers) that are memoryful agents, not `Policy` files."""


def checkpoint_kind(path: str | Path) -> str | None:
    """The `kind` in a safetensors checkpoint's header, or None for a file that is not one (or not readable)."""
    try:
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            if not 0 < n < 100_000_000:
                return None
            header = json.loads(f.read(n))
    except (OSError, ValueError):
        return None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    return meta.get("kind") if isinstance(meta, dict) else None


def is_agent_file(path: str | Path) -> bool:
    """A rule file (.json) or a checkpoint of an AGENT_KINDS kind: the policy node runs it as a rule."""
    p = Path(path)
    return p.suffix == ".json" or (p.is_file() and checkpoint_kind(p) in AGENT_KINDS)


def load_agent_file(path: str | Path, num_streams: int = 1) -> Any:
    """The agent of a rule file or a hindsight policy checkpoint, with `num_streams` streams."""
    if Path(path).suffix == ".json":
        from cogol_ros.inventory.rules import load_rule

        return load_rule(path, num_streams)
    kind = checkpoint_kind(path)
    if kind == "hindsight-policy":
        from cogol_ros.inventory.hindsight_po import HindsightPolicy

        return HindsightPolicy.load(path, num_streams)
    if kind == "scaled-hindsight-policy":
        from cogol_ros.inventory.scaled_hindsight import ScaledHindsightPolicy

        return ScaledHindsightPolicy.load(path, num_streams)
    if kind == "seasonal-hindsight-policy":
        from cogol_ros.inventory.seasonal_hindsight import SeasonalHindsightPolicy

        return SeasonalHindsightPolicy.load(path, num_streams)
    raise ValueError(f"{path}: neither a rule file (.json) nor a checkpoint of kind {', '.join(AGENT_KINDS)} "
                     f"(its kind: {kind!r})")
