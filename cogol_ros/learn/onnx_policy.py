"""The deployable policy on onnxruntime: the graphs `cogol export` writes, run without torch.

`OnnxPolicy` acts as `cogol_ros.learn.policy.Policy` does (same methods, same input checks, same errors),
so the belief and policy nodes, `evaluate_policy` and the tests take either. It reads everything from the
export: the two graphs (`encoder_step.onnx`: situation + hidden -> belief + next hidden; `actor.onnx`:
agent input -> action) and, in each file's metadata (ONNX metadata_props), the checkpoint's description
(layouts, names, bounds) that the nodes check against the contract. Nothing here imports torch: a robot
that deploys a policy needs numpy and onnxruntime only.

An export is a folder holding `actor.onnx` (and `encoder_step.onnx` for an input with a belief), or one of
those files: a belief node given `encoder_step.onnx` and a policy node given `actor.onnx` each load what
they run, and the other graph of the same folder when it is there.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cogol_ros.envs import resolve_meta
from cogol_ros.learn.inputs import DeployedPolicy, check_part, finite_action, network_input, situation32
from cogol_ros.learn.onnx_wire import ExportError, metadata_props

ACTOR_FILE = "actor.onnx"
ENCODER_FILE = "encoder_step.onnx"
FORMAT = "cogol-ros-onnx"
FORMAT_VERSION = 1
GRAPHS = {"actor": ACTOR_FILE, "encoder_step": ENCODER_FILE}
"""Graph kind (metadata "cogol.graph") -> its file name in an export folder."""


def is_export(path: str | Path) -> bool:
    """Whether `path` names an export (a folder with actor.onnx, or a .onnx file) rather than a checkpoint."""
    p = Path(path)
    return (p.is_dir() and (p / ACTOR_FILE).is_file()) or p.suffix == ".onnx"


@dataclass(frozen=True)
class Graph:
    """One exported graph: its file, its kind, the checkpoint description and the I/O it was written with."""

    path: Path
    kind: str
    meta: dict[str, Any]
    io: dict[str, Any]
    normalizer: dict[str, Any]
    source_sha256: str
    layout: dict[str, Any] | None = None
    """The env's message layout as `cogol export` wrote it (`cogol_ros.deploy.contract.Layout.to_dict`), or None
    for an export written before exports carried it."""


def _session(path: Path, threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads is not None:  # a node: one small graph per message, more threads only contend
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    opts.log_severity_level = 3  # errors only
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types for unreadable models
        raise ExportError(f"{path}: not a readable ONNX model ({type(e).__name__}: {e})") from None


def read_graph(session, path: Path) -> Graph:
    """The metadata of one loaded graph, checked: the format, a known kind, the description."""
    return _graph(session.get_modelmeta().custom_metadata_map, path)


def _graph(props: dict[str, str], path: Path) -> Graph:
    if props.get("cogol.format") != FORMAT:
        raise ExportError(f"{path}: not a cogol-ros export (no cogol.format metadata; write one with "
                          f"`cogol export CHECKPOINT --out DIR`)")
    if props.get("cogol.format_version") != str(FORMAT_VERSION):
        raise ExportError(f"{path}: export format version {props.get('cogol.format_version')!r}, this code reads "
                          f"{FORMAT_VERSION}")
    kind = props.get("cogol.graph")
    if kind not in GRAPHS:
        raise ExportError(f"{path}: graph kind {kind!r} is none of {sorted(GRAPHS)}")
    try:
        meta, io, norm = (json.loads(props[k]) for k in ("cogol.meta", "cogol.io", "cogol.normalizer"))
        sha = props["cogol.source_sha256"]
        lay = json.loads(props["cogol.layout"]) if "cogol.layout" in props else None
    except (KeyError, json.JSONDecodeError) as e:
        raise ExportError(f"{path}: metadata incomplete or not JSON ({e})") from None
    resolved = resolve_meta(meta) if isinstance(meta, dict) else meta  # an export of before: model=lost_sales
    if isinstance(lay, dict) and isinstance(meta, dict) and lay.get("env") == meta.get("env") != resolved.get("env"):
        lay = {**lay, "env": resolved["env"]}  # its layout names the old spelling's env too
    return Graph(path, kind, resolved, io, norm, sha, lay)


def _files(path: str | Path) -> dict[str, Path]:
    """kind -> file of the graphs an export path names: a folder's, or one file and its sibling."""
    p = Path(path)
    if p.is_dir():
        if not (p / ACTOR_FILE).is_file():
            raise ExportError(f"{p}: no {ACTOR_FILE} in this folder (write an export with `cogol export`)")
        return {k: p / f for k, f in GRAPHS.items() if (p / f).is_file()}
    if not p.is_file():
        raise ExportError(f"{p}: no such export (a folder from `cogol export`, or one of its .onnx files)")
    files = {k: p.parent / f for k, f in GRAPHS.items() if (p.parent / f).is_file() and p.parent / f != p}
    named = next((k for k, f in GRAPHS.items() if p.name == f), None)
    files[named or "given"] = p
    return files


def collect_graphs(path: str | Path, open_graph: Callable[[Path], tuple[Any, Graph]]) -> dict[str, tuple[Any, Graph]]:
    """kind -> `open_graph(file)` (a runner of the graph, its Graph) of each graph an export path names, checked:
    one graph a kind, all from one checkpoint. The backends differ only in `open_graph`."""
    out: dict[str, tuple[Any, Graph]] = {}
    for f in _files(path).values():
        runner, g = open_graph(f)
        if g.kind in out:
            raise ExportError(f"{path}: two {g.kind} graphs ({out[g.kind][1].path}, {f})")
        out[g.kind] = (runner, g)
    if len({g.source_sha256 for _, g in out.values()}) > 1:
        raise ExportError(f"{path}: its graphs were exported from different checkpoints "
                          f"({', '.join(f'{g.path.name}: {g.source_sha256[:12]}' for _, g in out.values())})")
    return out


def _onnxruntime_graph(f: Path, threads: int | None) -> tuple[Any, Graph]:
    sess = _session(f, threads)
    return sess, read_graph(sess, f)


def load_graphs(path: str | Path, threads: int | None = None) -> dict[str, tuple[Any, Graph]]:
    """kind -> (onnxruntime session, its Graph) of an export path; the graphs must come from one checkpoint."""
    return collect_graphs(path, lambda f: _onnxruntime_graph(f, threads))


def read_meta(path: str | Path) -> dict[str, Any]:
    """The checkpoint description an export carries (what `checkpoint.load(...)[1]` gives for the original), with
    load_graphs' checks (format, kinds, one source checkpoint), read from the files' metadata without onnxruntime."""
    graphs = collect_graphs(path, lambda f: (None, _graph(metadata_props(f), f)))
    return next(iter(graphs.values()))[1].meta


class OnnxPolicy(DeployedPolicy):
    """An exported agent: its actor and encoder-step graphs, the layouts they were trained on, N belief streams."""

    backend = "onnx"

    def __init__(self, graphs: dict[str, tuple[Any, Graph]], num_streams: int = 1):
        if not graphs:
            raise ExportError("no graph given")
        self.graphs = graphs
        self._take_layout(next(iter(graphs.values()))[1].meta, num_streams)
        self._actor = graphs.get("actor", (None, None))[0]
        self._encoder = graphs.get("encoder_step", (None, None))[0]
        self._hidden_dim = int(graphs["encoder_step"][1].io["hidden_dim"]) if self._encoder is not None else 0
        self.hidden = np.zeros((num_streams, self._hidden_dim), dtype=np.float32)

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1, threads: int | None = None,
             needs: tuple[str, ...] | None = None) -> "OnnxPolicy":
        """The graphs of an export (a folder, or one of its files and its sibling); `threads` caps
        onnxruntime's threads (a node passes 1). `needs`: the graphs the caller runs (default: all the
        input needs, the actor and, with a belief, the encoder step); a missing one is an ExportError."""
        policy = cls(cls.open_graphs(path, threads), num_streams)
        if needs is None:
            needs = ("actor", "encoder_step") if policy.uses_belief else ("actor",)
        for kind in needs:
            policy._need(kind)
        return policy

    @staticmethod
    def open_graphs(path: str | Path, threads: int | None) -> dict[str, tuple[Any, Graph]]:
        """The graphs `load` runs: onnxruntime sessions (a subclass runs them on another backend)."""
        return load_graphs(path, threads)

    def with_streams(self, num_streams: int) -> "OnnxPolicy":
        """The same graphs with `num_streams` fresh belief streams (batched evaluation)."""
        return type(self)(self.graphs, num_streams)

    @property
    def message_layout(self) -> dict[str, Any] | None:
        """The message layout the export carries (`Graph.layout`), or None for an older export."""
        return next(iter(self.graphs.values()))[1].layout

    @property
    def paths(self) -> dict[str, Path]:
        return {k: g.path for k, (_, g) in self.graphs.items()}

    def _need(self, kind: str):
        sess = self._actor if kind == "actor" else self._encoder
        if sess is None:
            loaded = ", ".join(str(p) for p in self.paths.values())
            raise ExportError(f"this export has no {GRAPHS[kind]} (loaded: {loaded}); give the export folder"
                              + ("" if kind == "actor" or self.uses_belief else f" ({self.algo} has no belief)"))
        return sess

    def reset(self, idx: np.ndarray | None = None) -> None:
        """A new episode on streams `idx` (all by default): the belief forgets its history."""
        if self._encoder is not None:
            self.hidden[slice(None) if idx is None else np.asarray(idx)] = 0.0

    def update_belief(self, situation: Any, idx: np.ndarray | None = None) -> np.ndarray:
        """Feed c_t of each stream; returns b_t (n, belief_dim). Empty for inputs without a belief."""
        c = check_part(self.input, "situation", situation)
        if not self.uses_belief:
            return np.zeros((len(c), 0))
        sess = self._need("encoder_step")
        c32 = situation32(c)
        rows = slice(None) if idx is None else np.asarray(idx)
        belief, hidden = sess.run(None, {"situation": c32, "hidden": self.hidden[rows]})
        self.hidden[rows] = hidden
        return belief.astype(np.float64)

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        """The deterministic action for the input's parts, (n, action_dim), as `Policy.act_from`."""
        x = network_input(self.input, state, {"situation": situation, "belief": belief, "z": z})
        (action,) = self._need("actor").run(None, {"agent_input": x})
        return finite_action(action)


def file_sha256(path: str | Path) -> str:
    """Hex digest of a file: which checkpoint an export came from."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
