"""Which runtime a deployed policy acts on: torch (`Policy`, a .safetensors checkpoint), onnxruntime (`OnnxPolicy`,
a `cogol export` folder or graph) or numpy alone (`NumpyPolicy`, the same export evaluated without onnxruntime).

The nodes ask here (`backend:=auto|torch|onnx|numpy`), so a node given an export never imports torch, and a
machine without torch runs an export with nothing else installed than numpy (and onnxruntime, for backend onnx).
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

from cogol_ros.envs import resolve_meta
from cogol_ros.learn.onnx_policy import is_export

BACKENDS = ("auto", "torch", "onnx", "numpy")
"""auto: torch for a checkpoint; for an export onnx where onnxruntime is installed, else numpy."""
EXPORT_BACKENDS = ("onnx", "numpy")
"""The backends that run an export (`cogol export`); torch runs the checkpoint."""


def onnxruntime_installed() -> bool:
    """Whether onnxruntime can be found here (looked up, not imported: an import costs a node ~20 MB)."""
    try:
        return importlib.util.find_spec("onnxruntime") is not None
    except (ImportError, ValueError):
        return False


def resolve(path: str | Path, backend: str = "auto") -> str:
    """The backend ("torch", "onnx" or "numpy") that runs `path`, or a ValueError saying what to give instead."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    export = is_export(path)
    if backend == "auto":
        return ("onnx" if onnxruntime_installed() else "numpy") if export else "torch"
    if backend in EXPORT_BACKENDS and not export:
        raise ValueError(f"backend {backend} runs an export, and {path} is none: write one with "
                         f"`cogol export {path} --out DIR` and give DIR (or its actor.onnx)")
    if backend == "torch" and export:
        raise ValueError(f"{path} is an ONNX export: backend torch runs the .safetensors checkpoint it came from "
                         f"(backends {' and '.join(EXPORT_BACKENDS)} run the export)")
    return backend


def load(path: str | Path, backend: str = "auto", num_streams: int = 1, threads: int | None = None,
         needs: tuple[str, ...] | None = None) -> Any:
    """The policy of `path` on its backend (`resolve`; auto falls back to numpy where onnxruntime is found but does
    not import). `threads` caps the runtime's threads (a node: 1; numpy's BLAS threads nothing this small);
    `needs`: the export's graphs the caller runs ("actor", "encoder_step"; default what the input needs)."""
    kind = resolve(path, backend)
    if kind == "onnx":
        from cogol_ros.learn.onnx_policy import OnnxPolicy

        try:
            return OnnxPolicy.load(path, num_streams, threads=threads, needs=needs)
        except ImportError as e:  # found but not importable (a broken or blocked install)
            if backend != "auto":
                raise ValueError(f"{path}: onnxruntime cannot be imported here ({e}): run the export with "
                                 f"backend:=numpy, or install onnxruntime") from None
            kind = "numpy"
    if kind == "numpy":
        from cogol_ros.learn.numpy_policy import NumpyPolicy

        return NumpyPolicy.load(path, num_streams, threads=threads, needs=needs)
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
                return resolve_meta(meta)  # a file of before: env inventory, model=lost_sales
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        pass
    from cogol_ros.learn import checkpoint

    return checkpoint.load(path, kind="policy")[1]
