"""Which runtime a deployed policy acts on: torch (`Policy`, a .safetensors checkpoint) or onnxruntime
(`OnnxPolicy`, a `cogol export` folder or graph).

The nodes ask here (`backend:=auto|torch|onnx`), so a node given an export never imports torch, and a
machine without torch runs an export with nothing else installed than numpy and onnxruntime.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cogol_ros.learn.onnx_policy import is_export

BACKENDS = ("auto", "torch", "onnx")
"""auto: onnx for an export, torch for a checkpoint."""


def resolve(path: str | Path, backend: str = "auto") -> str:
    """The backend ("torch" or "onnx") that runs `path`, or a ValueError saying what to give instead."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    export = is_export(path)
    if backend == "auto":
        return "onnx" if export else "torch"
    if backend == "onnx" and not export:
        raise ValueError(f"backend onnx runs an export, and {path} is none: write one with "
                         f"`cogol export {path} --out DIR` and give DIR (or its actor.onnx)")
    if backend == "torch" and export:
        raise ValueError(f"{path} is an ONNX export: backend torch runs the .safetensors checkpoint it came from")
    return backend


def load(path: str | Path, backend: str = "auto", num_streams: int = 1, threads: int | None = None,
         needs: tuple[str, ...] | None = None) -> Any:
    """The policy of `path` on its backend (`resolve`). `threads` caps the runtime's threads (a node: 1);
    `needs`: the onnx graphs the caller runs ("actor", "encoder_step"; default what the input needs)."""
    kind = resolve(path, backend)
    if kind == "onnx":
        from cogol_ros.learn.onnx_policy import OnnxPolicy

        return OnnxPolicy.load(path, num_streams, threads=threads, needs=needs)
    try:
        import torch
    except ImportError:
        raise ValueError(f"{path}: torch is not installed here, and a .safetensors checkpoint needs it: export it "
                         f"where torch is (`cogol export {path} --out DIR`) and give DIR") from None
    from cogol_ros.learn.policy import Policy

    if threads is not None:
        torch.set_num_threads(int(threads))
    # traced: the same bits as the modules at about half the CPU; only the networks the caller runs
    return Policy.load(path, num_streams, traced=tuple(needs) if needs else True)


def read_meta(path: str | Path) -> dict[str, Any]:
    """The checkpoint description of a checkpoint or an export, read from the file's header or metadata: neither
    torch nor onnxruntime is imported (a launcher reads it: `cogol up`, the launch file). A checkpoint whose header
    is not a policy checkpoint's is loaded in full, for checkpoint.load's exact error."""
    if is_export(path):
        from cogol_ros.learn.onnx_policy import read_meta as export_meta

        return export_meta(path)
    try:
        with open(path, "rb") as f:
            n = int.from_bytes(f.read(8), "little")
            header = json.loads(f.read(n)).get("__metadata__") if 0 < n < 100_000_000 else None
        if isinstance(header, dict) and header.get("kind") == "policy":
            meta = json.loads(header["meta"])
            if isinstance(meta, dict):
                return meta
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    from cogol_ros.learn import checkpoint

    return checkpoint.load(path, kind="policy")[1]
