"""The exported ONNX graphs evaluated in numpy: what `cogol export` writes, run without onnxruntime (and without
the onnx package: the model is read from its protobuf bytes, `cogol_ros.learn.onnx_wire`).

Why: onnxruntime costs a node about 30 MB resident (20 on import, 10 for its first session), a third of a lean
node's memory, for two graphs of a few dozen small operators (an MLP actor; a GRU step of the belief encoder with
its normaliser). `NumpyGraph` reads one .onnx file (graph, initializers, metadata_props), folds every node whose
inputs are all constant once at load, and runs the rest per call with numpy float32 operations, to ONNX's
semantics for the operators the exporter emits for these networks (`OPS`). A graph with any other operator, or
with an attribute outside what is evaluated here (a GRU run in reverse, say), is refused at load with one line that
names the backend that runs it (onnx), never mis-evaluated.

`NumpyGraph.run(output_names, feeds)` is onnxruntime's `InferenceSession.run`, so `OnnxPolicy`'s belief and
action code runs on it unchanged (`cogol_ros.learn.numpy_policy.NumpyPolicy`).
"""
from __future__ import annotations

import functools
import inspect
import struct
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cogol_ros.learn.onnx_wire import ExportError, fields, ints, props_of, signed

DTYPES = {1: np.float32, 2: np.uint8, 3: np.int8, 4: np.uint16, 5: np.int16, 6: np.int32, 7: np.int64, 9: np.bool_,
          10: np.float16, 11: np.float64, 12: np.uint32, 13: np.uint64}
"""ONNX TensorProto.DataType -> numpy dtype."""


class GraphError(ExportError):
    """A graph the numpy evaluator cannot read or does not evaluate."""


# -- protobuf ---------------------------------------------------------------------------------------------------
def _floats(wire: int, value, fmt: str = "f") -> list[float]:
    size = struct.calcsize(fmt)
    return list(struct.unpack(f"<{len(value) // size}{fmt}", value))


def read_tensor(data: bytes, where: str) -> tuple[str, np.ndarray]:
    """(name, array) of a TensorProto (raw_data or the typed repeated fields; external data is refused)."""
    dims: list[int] = []
    dtype, name, raw = 1, "", None
    typed: dict[int, list] = {}
    for number, wire, value in fields(data, where):
        if number == 1:
            dims += ints(wire, value, where)
        elif number == 2:
            dtype = value
        elif number == 8:
            name = value.decode()
        elif number == 9:
            raw = value
        elif number == 4:
            typed.setdefault(4, []).extend(_floats(wire, value) if wire != 0 else [value])
        elif number == 10:
            typed.setdefault(10, []).extend(_floats(wire, value, "d"))
        elif number in (5, 7, 11):
            typed.setdefault(number, []).extend(ints(wire, value, where))
        elif number == 14 and value == 1:
            raise GraphError(f"{where}: tensor {name!r} keeps its data in an external file, which is not read here")
    if dtype not in DTYPES:
        raise GraphError(f"{where}: tensor {name!r} has ONNX data type {dtype}, which the numpy backend does not read")
    np_type = np.dtype(DTYPES[dtype]).newbyteorder("<")
    if raw is not None:
        arr = np.frombuffer(raw, dtype=np_type)
    elif dtype == 10:  # float16 bits in int32_data
        arr = np.asarray(typed.get(5, []), dtype=np.uint16).view(np.float16)
    else:
        arr = np.asarray(next(iter(typed.values()), []), dtype=np_type)
    n = int(np.prod(dims)) if dims else 1
    if arr.size != n:
        raise GraphError(f"{where}: tensor {name!r} holds {arr.size} values for dims {dims}")
    return name, arr.astype(DTYPES[dtype], copy=True).reshape(dims)


ATTRIBUTE_FIELDS = {1: "f", 2: "i", 3: "s", 4: "t", 6: "floats", 7: "ints", 8: "strings"}
"""AttributeProto.type -> the field holding its value (5 GRAPH, 10 GRAPHS, 11+ sparse and type protos: not read)."""


def _attribute(data: bytes, where: str) -> tuple[str, Any]:
    """(name, value) of an AttributeProto: a number, a string, an array, or a list of them."""
    name, kind, out = "", None, {}
    for number, wire, value in fields(data, where):
        if number == 1:
            name = value.decode()
        elif number == 20:
            kind = value
        elif number == 2:
            out["f"] = _floats(wire, value)[0]
        elif number == 3:
            out["i"] = signed(value)
        elif number == 4:
            out["s"] = value.decode()
        elif number == 5:
            out["t"] = read_tensor(value, where)[1]
        elif number == 7:
            out.setdefault("floats", []).extend(_floats(wire, value))
        elif number == 8:
            out.setdefault("ints", []).extend(ints(wire, value, where))
        elif number == 9:
            out.setdefault("strings", []).append(value.decode())
        elif number in (6, 11):
            kind = 5
    field = ATTRIBUTE_FIELDS.get(kind) if kind is not None else next(iter(out), None)
    if field is None:
        raise GraphError(f"{where}: attribute {name!r} is of a kind the numpy backend does not read (a subgraph?); "
                         f"run this export with backend:=onnx (onnxruntime)")
    return name, out.get(field, [] if field in ("floats", "ints", "strings") else None)


class Node:
    """One NodeProto: its operator, inputs, outputs and attributes."""

    def __init__(self, data: bytes, where: str):
        self.inputs: list[str] = []
        self.outputs: list[str] = []
        self.name = self.op = self.domain = ""
        self.attrs: dict[str, Any] = {}
        for number, wire, value in fields(data, where):
            if number == 1:
                self.inputs.append(value.decode())
            elif number == 2:
                self.outputs.append(value.decode())
            elif number == 3:
                self.name = value.decode()
            elif number == 4:
                self.op = value.decode()
            elif number == 5:
                k, v = _attribute(value, where)
                self.attrs[k] = v
            elif number == 7:
                self.domain = value.decode()


def _value_name(data: bytes, where: str) -> str:
    return next((v.decode() for n, w, v in fields(data, where) if n == 1), "")


def read_model(path: str | Path) -> tuple[list[Node], dict[str, np.ndarray], list[str], list[str], dict[str, str]]:
    """(nodes, initializers, input names, output names, metadata_props) of an .onnx file. The operators are read in
    both forms their opsets gave them (Slice's, Clip's, Squeeze's and Unsqueeze's parameters as attributes or as
    inputs), so the opset itself is not needed."""
    where = str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise GraphError(f"{where}: cannot read ({e.strerror})") from None
    props = props_of(data, where)
    graph = next((value for number, wire, value in fields(data, where) if number == 7 and wire == 2), None)
    if graph is None:
        raise GraphError(f"{where}: not a readable ONNX model (no graph)")
    nodes, inits, inputs, outputs = [], {}, [], []
    for number, wire, value in fields(graph, where):
        if number == 1:
            nodes.append(Node(value, where))
        elif number == 5:
            name, arr = read_tensor(value, where)
            inits[name] = arr
        elif number == 11:
            inputs.append(_value_name(value, where))
        elif number == 12:
            outputs.append(_value_name(value, where))
    return nodes, inits, [i for i in inputs if i not in inits], outputs, props


# -- operators --------------------------------------------------------------------------------------------------
def _sigmoid(x: np.ndarray) -> np.ndarray:
    """1 / (1 + exp(-x)) as 0.5 (1 + tanh(x / 2)): the same function, without exp's overflow for very negative x."""
    half = x.dtype.type(0.5)
    return half * (np.tanh(half * x) + x.dtype.type(1))


def _div(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if np.issubdtype(a.dtype, np.integer):  # C's truncating division, as ONNX's Div on integers
        q = np.abs(a) // np.abs(b)
        return (q * np.sign(a) * np.sign(b)).astype(a.dtype)
    return a / b


def _gemm(a, b, c=None, *, alpha=1.0, beta=1.0, transA=0, transB=0):
    y = (a.T if transA else a) @ (b.T if transB else b)
    if alpha != 1.0:
        y = y * y.dtype.type(alpha)
    if c is not None:
        y = y + (c if beta == 1.0 else c * c.dtype.type(beta))
    return y


def _slice_index(ndim: int, starts, ends, axes=None, steps=None) -> tuple:
    """The numpy index of an ONNX Slice. For positive steps Python's slice clamps as ONNX does; for negative ones
    ONNX clamps the end into [-1, dim - 1], where -1 is "before the first" (Python's None)."""
    starts, ends = [int(v) for v in np.ravel(starts)], [int(v) for v in np.ravel(ends)]
    axes = list(range(len(starts))) if axes is None else [int(a) for a in np.ravel(axes)]
    steps = [1] * len(starts) if steps is None else [int(v) for v in np.ravel(steps)]
    index: list[Any] = [slice(None)] * ndim
    for start, end, axis, step in zip(starts, ends, axes, steps):
        if step > 0:
            index[axis] = slice(start, end, step)
        else:
            index[axis] = ("neg", start, end, step)
    return tuple(index)


def _resolve_index(index: tuple, shape: tuple[int, ...]) -> tuple:
    out = []
    for axis, ix in enumerate(index):
        if isinstance(ix, tuple):
            _, start, end, step = ix
            dim = shape[axis]
            start, end = start + dim if start < 0 else start, end + dim if end < 0 else end
            start, end = min(max(start, 0), dim - 1), min(max(end, -1), dim - 1)
            ix = slice(start, None if end < 0 else end, step)
        out.append(ix)
    return tuple(out)


def _slice(x, starts=None, ends=None, axes=None, steps=None, **attrs):
    index = _slice_index(x.ndim, attrs.get("starts", starts), attrs.get("ends", ends), attrs.get("axes", axes), steps)
    return x[_resolve_index(index, x.shape)]


def _axes(x, axes, attr):
    a = attr if axes is None else [int(v) for v in np.ravel(axes)]
    return None if a is None else tuple(int(v) for v in a)


def _unsqueeze(x, axes=None, **attrs):
    a = _axes(x, axes, attrs.get("axes"))
    return np.expand_dims(x, tuple(v + x.ndim + len(a) if v < 0 else v for v in a))


def _squeeze(x, axes=None, **attrs):
    a = _axes(x, axes, attrs.get("axes"))
    return np.squeeze(x) if a is None else np.squeeze(x, axis=a)


def _clip(x, lo=None, hi=None, **attrs):
    lo = attrs.get("min", lo)
    hi = attrs.get("max", hi)
    if lo is not None:
        x = np.maximum(x, np.asarray(lo, dtype=x.dtype))
    if hi is not None:
        x = np.minimum(x, np.asarray(hi, dtype=x.dtype))
    return x


def _constant(**attrs):
    if "value" in attrs:
        return np.asarray(attrs["value"])
    for key, dtype in (("value_float", np.float32), ("value_floats", np.float32), ("value_int", np.int64),
                       ("value_ints", np.int64)):
        if key in attrs:
            return np.asarray(attrs[key], dtype=dtype)
    raise GraphError(f"a Constant of attributes {sorted(attrs)}, which the numpy backend does not read")


def _constant_of_shape(shape, value=None):
    fill = np.zeros(1, np.float32) if value is None else np.asarray(value)
    return np.full(tuple(int(v) for v in np.ravel(shape)), fill.ravel()[0], dtype=fill.dtype)


def _gru(x, w, r, b=None, sequence_lens=None, initial_h=None, *, hidden_size, linear_before_reset=0, **_):
    """ONNX GRU, forward, default activations (sigmoid, tanh), gates in z, r, h order; X (T, n, I)."""
    h_dim = int(hidden_size)
    w, r = w[0], r[0]
    wb, rb = (b[0, :3 * h_dim], b[0, 3 * h_dim:]) if b is not None else (0.0, 0.0)
    h = initial_h[0] if initial_h is not None else np.zeros((x.shape[1], h_dim), x.dtype)
    ys = []
    for xt in x:
        gx = xt @ w.T + wb
        gh = h @ r.T + rb
        zr = _sigmoid(gx[:, :2 * h_dim] + gh[:, :2 * h_dim])  # the update and reset gates in one pass
        z, rt = zr[:, :h_dim], zr[:, h_dim:]
        if linear_before_reset:
            cand = np.tanh(gx[:, 2 * h_dim:] + rt * gh[:, 2 * h_dim:])
        else:
            rbh = rb[2 * h_dim:] if b is not None else 0.0
            cand = np.tanh(gx[:, 2 * h_dim:] + (rt * h) @ r[2 * h_dim:].T + rbh)
        h = (1.0 - z) * cand + z * h
        ys.append(h)
    return np.stack(ys)[:, None], h[None]


def _check_gru(node: Node) -> str | None:
    a = node.attrs
    if a.get("direction", "forward") != "forward":
        return f"direction {a['direction']!r}"
    if a.get("layout", 0) != 0:
        return "layout 1"
    if "clip" in a:
        return "clip"
    if [s.lower() for s in a.get("activations", ["Sigmoid", "Tanh"])] != ["sigmoid", "tanh"]:
        return f"activations {a['activations']}"
    if len(node.inputs) > 4 and node.inputs[4]:
        return "sequence_lens"
    return None


OPS: dict[str, Callable[..., Any]] = {
    "Add": lambda a, b: a + b, "Sub": lambda a, b: a - b, "Mul": lambda a, b: a * b, "Div": _div,
    "Max": lambda *xs: functools.reduce(np.maximum, xs), "Min": lambda *xs: functools.reduce(np.minimum, xs),
    "Relu": lambda x: np.maximum(x, x.dtype.type(0)), "Tanh": np.tanh, "Exp": np.exp, "Sigmoid": _sigmoid,
    "Softplus": lambda x: np.logaddexp(x.dtype.type(0), x), "Identity": lambda x: x,
    "Clip": _clip, "Gemm": _gemm, "MatMul": lambda a, b: a @ b, "GRU": _gru,
    "Cast": lambda x, *, to: x.astype(DTYPES[to]), "Concat": lambda *xs, axis: np.concatenate(xs, axis=axis),
    "Slice": _slice, "Gather": lambda x, idx, *, axis=0: np.take(x, idx, axis=axis),
    "Shape": lambda x: np.asarray(x.shape, dtype=np.int64), "Unsqueeze": _unsqueeze, "Squeeze": _squeeze,
    "Transpose": lambda x, *, perm=None: np.transpose(x, perm), "Constant": _constant,
    "ConstantOfShape": _constant_of_shape,
}
"""The operators evaluated here (those torch's exporter writes for the actor and the encoder step, and a few
neighbours of theirs), each to its ONNX definition."""

CHECKS: dict[str, Callable[[Node], str | None]] = {"GRU": _check_gru}
"""Per operator: what of a node's attributes the evaluator does not cover (None: it covers them all)."""


SHAPE_INPUTS = {"Slice": (1, 2, 3, 4), "Unsqueeze": (1,), "Squeeze": (1,), "ConstantOfShape": (0,)}
"""Inputs whose values set the shape of an operator's output (the others' shapes do)."""
CONST, SHAPE, DATA = "const", "shape", "data"
"""What a value depends on: nothing (folded at load), the inputs' shapes only (computed once per input shapes), or
the inputs' values (computed every call)."""
MAX_PLANS = 16


class NumpyGraph:
    """One .onnx file, evaluated in numpy: `run` as onnxruntime's `InferenceSession.run`.

    At load, every node whose inputs are constants is evaluated once; of the rest, those that depend on the inputs'
    shapes alone (Shape, and the arithmetic on it that sizes a Slice) are evaluated on the first call with given
    input shapes and kept for the next ones (a plan per shapes), which leave only the nodes on the data's path, their
    constant arguments bound (a Slice's index, an Unsqueeze's shape)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        nodes, values, self.inputs, self.outputs, self.metadata = read_model(path)
        for node in nodes:
            why = None
            if node.domain not in ("", "ai.onnx"):
                why = f"domain {node.domain!r}"
            elif node.op not in OPS:
                why = "an operator it does not evaluate"
            elif node.op in CHECKS:
                why = CHECKS[node.op](node)
            if why is None:
                try:
                    inspect.signature(OPS[node.op]).bind_partial(**node.attrs)
                except TypeError:
                    why = f"attributes {sorted(node.attrs)}"
            if why is not None:
                raise GraphError(f"{path}: the numpy backend cannot run ONNX {node.op} node {node.name or '?'} "
                                 f"({why}); run this export with backend:=onnx (onnxruntime)")
        kind = dict.fromkeys(values, CONST)
        kind.update(dict.fromkeys(self.inputs, DATA))
        static = dict.fromkeys([*values, *self.inputs], True)  # whether its shape follows from the inputs' shapes
        self.nodes: list[Node] = []
        for node in nodes:
            ins = [i for i in node.inputs if i]
            unknown = [i for i in ins if i not in kind]
            if unknown:
                raise GraphError(f"{path}: node {node.name or node.op} reads {unknown}, which no earlier node writes")
            if all(kind[i] == CONST for i in ins):  # constant folding
                self._store(values, node.outputs, OPS[node.op](*(values.get(i) if i else None for i in node.inputs),
                                                               **node.attrs))
                kind.update(dict.fromkeys(node.outputs, CONST))
                static.update(dict.fromkeys(node.outputs, True))
                continue
            sized = all(static[i] for i in ins) and all(
                kind.get(node.inputs[k], CONST) != DATA for k in SHAPE_INPUTS.get(node.op, ()) if k < len(node.inputs))
            if node.op == "Shape":
                out = SHAPE if static[ins[0]] else DATA
            else:
                out = SHAPE if all(kind[i] != DATA for i in ins) else DATA
            kind.update(dict.fromkeys(node.outputs, out))
            static.update(dict.fromkeys(node.outputs, sized))
            self.nodes.append(node)
        missing = [o for o in self.outputs if o not in kind]
        if missing:
            raise GraphError(f"{path}: graph outputs {missing} are computed by no node")
        self.constants, self.kind, self.static = values, kind, static
        self._plans: dict[tuple, tuple[dict[str, np.ndarray], list]] = {}

    @staticmethod
    def _store(values: dict[str, np.ndarray], names: list[str], out) -> None:
        outs = out if isinstance(out, tuple) else (out,)
        for name, value in zip(names, outs):
            if name:
                values[name] = np.asarray(value)

    def _plan(self, feeds: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], list]:
        """Every node run once on `feeds`; then the values that depend on shapes only, and the data nodes with their
        other arguments bound."""
        values = dict(self.constants)
        values.update(feeds)
        for node in self.nodes:
            self._store(values, node.outputs, OPS[node.op](*(values[i] if i else None for i in node.inputs),
                                                           **node.attrs))
        fixed = {k: v for k, v in values.items() if self.kind.get(k, DATA) != DATA}
        steps = []
        for node in self.nodes:
            if self.kind[node.outputs[0]] == DATA:
                steps.append(self._bind(node, fixed, values))
        return fixed, steps

    def _bind(self, node: Node, fixed: dict[str, np.ndarray], values: dict[str, np.ndarray]):
        """(callable of the node's data inputs, their names, the outputs). What is bound from this call's values (a
        shape, an index resolved against one) is bound only where that shape follows from the inputs' shapes."""
        fn, attrs = OPS[node.op], node.attrs
        data = [i for i in node.inputs if i and i not in fixed]
        if node.op == "Slice" and data == node.inputs[:1] and self.static[data[0]]:
            x = values[data[0]]
            params = [fixed[i] if i else None for i in node.inputs[1:]]
            index = _resolve_index(_slice_index(x.ndim, *([attrs.get("starts"), attrs.get("ends"),
                                                           attrs.get("axes")] if not params else params)), x.shape)
            return (lambda v: v[index]), data, node.outputs
        if node.op == "Cast" and data == node.inputs[:1] and values[data[0]].dtype == DTYPES[attrs["to"]]:
            return (lambda v: v), data, node.outputs  # a cast to the type it has: the same values
        if node.op == "Gather" and data == node.inputs[:1] and fixed[node.inputs[1]].ndim == 0:
            at = (slice(None),) * (attrs.get("axis", 0) % values[data[0]].ndim) + (int(fixed[node.inputs[1]]),)
            return (lambda v: v[at]), data, node.outputs
        if node.op in ("Unsqueeze", "Squeeze") and data == node.inputs[:1] and self.static[node.outputs[0]]:
            shape = values[node.outputs[0]].shape
            return (lambda v: v.reshape(shape)), data, node.outputs
        slots = [fixed[i] if i in fixed else (None if not i else _DATA_SLOT) for i in node.inputs]
        if all(s is _DATA_SLOT for s in slots):
            return (functools.partial(fn, **attrs) if attrs else fn), data, node.outputs

        def bound(*args):
            it = iter(args)
            return fn(*(next(it) if s is _DATA_SLOT else s for s in slots), **attrs)

        return bound, data, node.outputs

    def run(self, output_names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The graph's outputs (`output_names`, None: all, in the graph's order) for the inputs `feeds`."""
        missing = [i for i in self.inputs if i not in feeds]
        if missing:
            raise GraphError(f"{self.path}: inputs {missing} not given")
        feeds = {k: np.asarray(v) for k, v in feeds.items()}
        key = tuple((k, feeds[k].shape, feeds[k].dtype.str) for k in self.inputs)
        plan = self._plans.get(key)
        if plan is None:
            if len(self._plans) >= MAX_PLANS:
                self._plans.pop(next(iter(self._plans)))
            plan = self._plans[key] = self._plan(feeds)
        fixed, steps = plan
        values = {**fixed, **feeds}
        for fn, ins, outs in steps:
            out = fn(*[values[i] for i in ins])
            if len(outs) == 1:
                values[outs[0]] = out
            else:
                self._store(values, outs, out)
        names = self.outputs if output_names is None else output_names
        return [np.asarray(values[o]) if self.kind.get(o) == DATA else np.array(values[o]) for o in names]


_DATA_SLOT = object()
"""A bound node's placeholder for an argument that comes from the data."""
