"""Every learner of the library behind one interface: what `cogol train --algo NAME` runs.

Two kinds share it. The SAC family (COGOL and its baselines, `learn.agent_input.ALGORITHMS`) learns by interacting
with an env, through `learn.trainer.train`. The hindsight learners (`LEARNERS`) learn through a differentiable
plant on demand paths, since demand is exogenous: the lost-sales benchmark family's (`hindsight`), the scale-free
lost-sales one (`scaled-hindsight`) and the seasonal warehouse's (`seasonal-hindsight`). What they share is SB3's
small interface, kept as functions and file kinds rather than one base class:

- **train**: `train(config, out_dir, progress) -> policy file`, from a typed config (a frozen dataclass whose every
  field is saved in the file), resumable: a killed run goes on from out_dir's resume file, a finished one returns;
- **load**: the file says its kind, and one loader reads every kind (`load`: `inventory.agent_files.load_agent_file`
  for the memoryful agents, `learn.policy.Policy.load` for SAC's);
- **act**: `with_streams(n)`, `reset(idx)` and `step(state, situation)` (or `act_from` for SAC's policies), what the
  policy node, `cogol eval`, `cogol backtest` and `cogol adapt` call;
- **save**: `agent.save(path)` writes a file `load` reads back to the same actions.

Importing this module imports neither torch nor a learner: `cogol --help` lists the names from here.
"""
from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from cogol_ros.config_json import from_json


@dataclass(frozen=True)
class Learner:
    """A hindsight learner: its name, env, one-line summary, and where its config class and train function live."""

    name: str
    env: str
    summary: str
    module: str
    config_name: str
    train_name: str

    def config_class(self) -> type:
        return getattr(importlib.import_module(self.module), self.config_name)

    def config(self, settings: dict[str, Any]) -> Any:
        """The config of `settings` (field -> value) over the defaults; a ValueError names any unknown field and
        lists the valid ones."""
        cls = self.config_class()
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(settings) - set(names))
        if unknown:
            raise ValueError(f"--set {unknown[0]}: {self.name} has no such setting (valid: {', '.join(names)})")
        return from_json(cls, settings)

    def train(self, cfg: Any, out_dir: str | Path, progress: bool = True) -> Path:
        return getattr(importlib.import_module(self.module), self.train_name)(cfg, out_dir, progress=progress)


LEARNERS: dict[str, Learner] = {l.name: l for l in (
    Learner("hindsight", "lost_sales",
            "lost sales, the benchmark family (means 4-20, L <= 10): order-up-to and cap from a Kaplan-Meier estimate "
            "and COGOL's belief over censored sales", "cogol_ros.inventory.hindsight_po", "HindsightConfig",
            "train_hindsight"),
    Learner("scaled-hindsight", "lost_sales",
            "lost sales at any scale (0.05 to 10,000 a period, L <= 30): order-up-to and cap in units of the "
            "censored-demand estimate", "cogol_ros.inventory.scaled_hindsight", "ScaledHindsightConfig", "train"),
    Learner("seasonal-hindsight", "inventory",
            "the seasonal warehouse (k SKUs, any scale): a residual on the EWMA order-up-to rule",
            "cogol_ros.inventory.seasonal_hindsight", "SeasonalHindsightConfig", "train"),
)}


def parse_setting(text: str) -> tuple[str, Any]:
    """NAME=VALUE with VALUE read as JSON where it is JSON (2000, 0.5, [64, 64], {"a": 1}, null), else as a string
    (a path)."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise ValueError(f"--set {text!r}: expected NAME=VALUE")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


def load(path: str | Path, num_streams: int = 1) -> Any:
    """The agent of any file the CLI acts with, by its kind: a rule file (.json) or a hindsight policy
    (`inventory.agent_files`), else a SAC-family policy checkpoint on torch or its export (`cogol export`) on
    onnxruntime or numpy (`learn.backends.load`)."""
    from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file

    if is_agent_file(path):
        return load_agent_file(path, num_streams)
    from cogol_ros.learn import backends

    return backends.load(path, num_streams=num_streams)
