"""Node parameters declared from a config dataclass: one source for defaults, descriptions and checks.

`declare_config(node, Config, live={...})` declares one ROS parameter per field of `Config` with the
field's default, its docstring as the description (what `ros2 param describe` prints), a range where
`RANGES` of the class gives one, and `read_only` for every field not in `live`. A field in `live` can be
changed while the node runs (`ros2 param set`): `live[name]` says when the change takes effect (it is
added to the description), the change is checked by building the config again (the dataclass's own
checks; a refusal carries its reason back to `ros2 param set`), then handed to the node's `apply`
callback, and logged. A read-only parameter is refused by rclpy itself ("read-only").

Numbers stay dynamically typed: on the command line `rate:=50` is an integer and `z:=[3]` a list of
integers, and the config's `from_params` turns them into floats.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import textwrap
from functools import lru_cache
from typing import Any, Callable


@lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """{field name: its docstring} of a dataclass, read from the source (the string right after the field)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, after in zip(body, body[1:]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) \
                    and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) \
                    and isinstance(after.value.value, str):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        raise ValueError(f"field {f.name} has no default: it cannot be a node parameter")
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, dict):  # JSON objects travel as a string parameter
        return ""
    return value


def descriptor(name: str, doc: str, read_only: bool, bounds: tuple[float, float] | None = None,
               integer: bool = False):
    """A ParameterDescriptor: description, read_only, an integer or floating point range."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(name=name, description=doc, read_only=read_only, dynamic_typing=True)
    if bounds is not None:
        lo, hi = bounds
        if integer:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(min(hi, 2**62)), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                         to_value=float(hi if math.isfinite(hi) else 1e300), step=0.0)]
        d.additional_constraints = f"in [{lo:g}, {hi:g}]" if math.isfinite(hi) else f">= {lo:g}"
    return d


def declare_config(node, cls: type, live: dict[str, str] | None = None, skip: tuple[str, ...] = (),
                   apply: Callable[[Any], None] | None = None, build: Callable[[dict], Any] | None = None,
                   extra: dict[str, tuple[Any, str]] | None = None) -> Any:
    """Declare `cls`'s fields (minus `skip`) and `extra` ({name: (default, description)}, read-only) as
    parameters of `node`; returns the config built from their values (`build`, default `cls.from_params`).

    With `live` and `apply`: a set of live parameters is checked by building the config again with the new
    values (a ValueError refuses the whole set, with its message as the reason) and then `apply(config)`
    runs; the change is logged with when it takes effect."""
    live = dict(live or {})
    build = build or getattr(cls, "from_params", None) or (lambda p: cls(**p))
    docs = field_docs(cls)
    ranges = getattr(cls, "RANGES", {})
    names = []
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        doc = docs.get(f.name, "")
        if f.name in live:
            doc = f"{doc} Settable at runtime: takes effect {live[f.name]}."
        default = _default(f)
        integer = isinstance(default, int) and not isinstance(default, bool)
        node.declare_parameter(f.name, default,
                               descriptor(f.name, doc, f.name not in live, ranges.get(f.name), integer))
        names.append(f.name)
    for name, (default, doc) in (extra or {}).items():
        node.declare_parameter(name, default, descriptor(name, doc, read_only=name not in live))
    values = {n: node.get_parameter(n).value for n in names}
    cfg = build(values)

    if live and apply is not None:
        state = {"values": values}

        def on_set(params):
            from rcl_interfaces.msg import SetParametersResult

            changed = {p.name: p.value for p in params if p.name in state["values"]}
            if not changed:
                return SetParametersResult(successful=True)
            try:
                new = build({**state["values"], **changed})
            except (ValueError, TypeError, KeyError) as e:
                node.get_logger().warning(f"refused {', '.join(f'{k}={v!r}' for k, v in changed.items())}: {e}")
                return SetParametersResult(successful=False, reason=str(e))
            state["values"].update(changed)
            apply(new)
            for k, v in changed.items():
                node.get_logger().info(f"parameter {k} set to {v!r}: takes effect {live.get(k, 'now')}")
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(on_set)
    return cfg
