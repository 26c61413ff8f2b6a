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

from cogol_ros.learn.numpy_graph import NumpyGraph
from cogol_ros.learn.onnx_policy import Graph, OnnxPolicy, _graph, collect_graphs


def load_graphs(path: str | Path) -> dict[str, tuple[NumpyGraph, Graph]]:
    """kind -> (numpy graph, its Graph) of an export path (`onnx_policy.load_graphs` without onnxruntime)."""
    def open_graph(f: Path) -> tuple[NumpyGraph, Graph]:
        graph = NumpyGraph(f)
        return graph, _graph(graph.metadata, f)

    return collect_graphs(path, open_graph)


class NumpyPolicy(OnnxPolicy):
    """An exported agent evaluated in numpy: its actor and encoder-step graphs, N belief streams. `load` is
    `OnnxPolicy.load`; its `threads` is accepted for the same call and not used: numpy's BLAS threads only products
    far larger than one stream's."""

    backend = "numpy"

    @staticmethod
    def open_graphs(path: str | Path, threads: int | None) -> dict[str, tuple[NumpyGraph, Graph]]:
        return load_graphs(path)
