"""The deployable policy on numpy alone: a `cogol export` run without onnxruntime (and without torch).

`NumpyPolicy` is `OnnxPolicy` with each graph evaluated by `cogol_ros.learn.numpy_graph.NumpyGraph` instead of an
onnxruntime session: the same export (folder, or one of its files and its sibling), the same checks of its metadata
(format, graph kinds, one source checkpoint), the same methods, input checks and errors. A node on it needs numpy
and rclpy, nothing more: about 30 MB less resident than on onnxruntime (docs/benchmarks.md, "Deploy: memory and
start"). An export whose graphs hold an operator the evaluator does not cover is refused at load, naming
backend:=onnx, which runs every export.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from cogol_ros.learn.numpy_graph import NumpyGraph
from cogol_ros.learn.onnx_policy import ExportError, Graph, OnnxPolicy, _files, _graph


def load_graphs(path: str | Path) -> dict[str, tuple[NumpyGraph, Graph]]:
    """kind -> (numpy graph, its Graph) of an export path (`onnx_policy.load_graphs` without onnxruntime)."""
    out: dict[str, tuple[Any, Graph]] = {}
    for f in _files(path).values():
        graph = NumpyGraph(f)
        g = _graph(graph.metadata, f)
        if g.kind in out:
            raise ExportError(f"{path}: two {g.kind} graphs ({out[g.kind][1].path}, {f})")
        out[g.kind] = (graph, g)
    if len({g.source_sha256 for _, g in out.values()}) > 1:
        raise ExportError(f"{path}: its graphs were exported from different checkpoints "
                          f"({', '.join(f'{g.path.name}: {g.source_sha256[:12]}' for _, g in out.values())})")
    return out


class NumpyPolicy(OnnxPolicy):
    """An exported agent evaluated in numpy: its actor and encoder-step graphs, N belief streams."""

    backend = "numpy"

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1, threads: int | None = None,
             needs: tuple[str, ...] | None = None) -> "NumpyPolicy":
        """The graphs of an export, as `OnnxPolicy.load`. `threads` is accepted for the same call and not used:
        numpy's BLAS threads only products far larger than one stream's."""
        policy = cls(load_graphs(path), num_streams)
        if needs is None:
            needs = ("actor", "encoder_step") if policy.uses_belief else ("actor",)
        for kind in needs:
            policy._need(kind)
        return policy

    def with_streams(self, num_streams: int) -> "NumpyPolicy":
        """The same graphs with `num_streams` fresh belief streams (batched evaluation)."""
        return NumpyPolicy(self.graphs, num_streams)
