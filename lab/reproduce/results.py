"""Where an experiment's results go and how they are written.

`cogol reproduce NAME --out DIR` writes DIR/NAME/<protocol>/ (`result_dir`): one folder per named protocol,
so no run overwrites another protocol's result. A run whose command changes what the protocol fixes (`--steps`,
`--seeds`, `--env-arg` ...) is not that protocol: its folder is the protocol's name with the changes after a
`+` (`variant`), e.g. DIR/tracking/10-seeds+steps=400/. Every `run_<name>` ends with `write_result`: NAME.json
and, where the experiment has a figure, NAME.png beside it.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

OPERATIONAL = frozenset({"workers", "ray_address", "domain_id", "timeout"})
"""Protocol fields that say how a run is carried out, not what it measures (a process pool or Ray gives the same
runs; a ROS domain or a time limit the same returns): changing them keeps the protocol's folder."""


def write_result(out_dir: str | Path, result: dict[str, Any], plot: Callable[[Path], None] | None = None,
                 name: str | None = None) -> Path:
    """Write `result` as out_dir/<name>.json (name: the result's "experiment") and, with `plot`, call it on
    out_dir/<name>.png; returns the JSON's path."""
    name = name or result["experiment"]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    path.write_text(json.dumps(portable(result, out), separators=(",", ":")))
    if plot is not None:
        plot(out / f"{name}.png")
    return path


PATH_KEYS = frozenset({"policy", "checkpoint", "offline_situations", "cogol_offline", "history_csv", "situations_csv",
                       "bag"})
"""The result fields that name a file: written relative to the result's folder (`portable`)."""


def portable(value: Any, out_dir: Path) -> Any:
    """`value` with every absolute file path of a `PATH_KEYS` field made relative to `out_dir`, so that a committed
    result names no folder of the machine that wrote it and the folder can move (a reader resolves the path
    against the result's folder)."""
    if isinstance(value, dict):
        return {k: (os.path.relpath(v, out_dir) if k in PATH_KEYS and isinstance(v, str) and os.path.isabs(v)
                    else portable(v, out_dir)) for k, v in value.items()}
    if isinstance(value, list):
        return [portable(v, out_dir) for v in value]
    return value


def _text(value: Any) -> str:
    if isinstance(value, dict):
        return "+".join(f"{k}={_text(v)}" for k, v in sorted(value.items()))
    if isinstance(value, (list, tuple)):
        return ",".join(_text(v) for v in value)
    if isinstance(value, str) and ("/" in value or value.endswith(".safetensors")):
        return Path(value).stem  # a file: its name
    return f"{value:g}" if isinstance(value, float) else str(value)


def variant(protocol: str, changed: dict[str, Any]) -> str:
    """The folder name of protocol `protocol` run with the fields `changed` (field -> value; operational fields
    and env_kwargs' items are spelt out as `k=v`): the protocol's own name when nothing that it fixes changed."""
    parts = {k: v for k, v in changed.items() if k not in OPERATIONAL and k != "env_kwargs"}
    parts.update(changed.get("env_kwargs") or {})
    if not parts:
        return protocol
    return protocol + "+" + "+".join(f"{k}={_text(v)}" for k, v in sorted(parts.items()))


def result_dir(root: str | Path, experiment: str, folder: str) -> Path:
    """root/<experiment>/<folder>: where `cogol reproduce <experiment> --out root` writes (folder: `variant`)."""
    if not folder or "/" in folder or folder in (".", ".."):
        raise ValueError(f"{experiment}: not a protocol folder name: {folder!r}")
    return Path(root) / experiment / folder
