"""Message <-> array conversions of the topic contract (msgs_doc/), as pure functions without rclpy.

Nodes build and read standard messages (`sensor_msgs/JointState`, `std_msgs/Float64MultiArray`,
`std_msgs/String`); everything they need to decide about the contents lives here, so it is unit-tested
without a ROS context and the same rules hold in every node.
JointState serves as the stamped, named vector of the contract: state (joint positions and velocities
as ros2_control's joint_state_broadcaster publishes them), situation and belief (`position` carries
the values) and action (`effort`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, fields
from importlib import resources
from typing import Any, Mapping, Sequence

import numpy as np

from cogol_ros.envs import adapter, get_spec, resolve_env


class ContractError(ValueError):
    """A message that breaks the contract (names, lengths, values, order); the node rejects it."""


class Rejected(ContractError):
    """A message a node does not use, with the `kind` it is counted under on /diagnostics
    (rejected_<topic>_<kind>). The contract's checks raise it with the kind they found: "empty", "length",
    "nonfinite", "names" (`finite_vector`, `by_name`), "range" (`Layout.check_situation`); the nodes add
    their own ("order", "duplicate", "stale", ...)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


NS_PER_S = 1_000_000_000

SAFE_MARK = "|safe:"
"""A safe action the policy node publishes carries header.frame_id = '<episode tag>|safe:<reason>'."""
SAFE_REASONS = ("timeout", "nonfinite", "invalid")


def safe_tag(tag: str, reason: str) -> str:
    """The frame_id of a safe action the policy node publishes for a step of episode `tag`."""
    if reason not in SAFE_REASONS:
        raise ValueError(f"safe action reason must be one of {SAFE_REASONS}, got {reason!r}")
    return f"{tag}{SAFE_MARK}{reason}"


def split_tag(frame_id: str) -> tuple[str, str | None]:
    """(episode tag, safe-action reason or None) of an action's frame_id."""
    tag, mark, reason = frame_id.partition(SAFE_MARK)
    return (tag, reason) if mark else (frame_id, None)


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """A stamp (sec, nanosec) as one integer of nanoseconds: the exact pairing and ordering key."""
    return int(sec) * NS_PER_S + int(nanosec)


def ns_to_stamp(stamp: int) -> tuple[int, int]:
    """Integer nanoseconds as the (sec, nanosec) of a header stamp or an episode event."""
    sec, nanosec = divmod(int(stamp), NS_PER_S)
    return sec, nanosec


def load_contract() -> dict[str, Any]:
    """msgs_doc/contract.yaml as a dict (topic names, types, QoS, layouts)."""
    import yaml

    return yaml.safe_load(resources.files("msgs_doc").joinpath("contract.yaml").read_text())


def finite_vector(values: Sequence[float], n: int, what: str) -> np.ndarray:
    """`values` as a float64 vector of length n, or Rejected "empty", "length" or "nonfinite" naming `what`."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise Rejected("empty", f"{what}: empty message")
    if v.size != n:
        raise Rejected("length", f"{what}: expected {n} values, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise Rejected("nonfinite", f"{what}: NaN or Inf in {v.tolist()}")
    return v


def by_name(expected: Sequence[str], names: Sequence[str], values: Sequence[float], what: str) -> np.ndarray:
    """Reorder named values into `expected` order; every expected name exactly once, no strangers
    (Rejected "names"; "empty" for no values, "nonfinite" as `finite_vector`)."""
    if len(values) == len(expected) and tuple(names) == tuple(expected):  # in order (a raw message's fast path)
        return finite_vector(values, len(expected), what)
    names = list(names)
    if len(values) == 0:
        raise Rejected("empty", f"{what}: empty message")
    if len(names) != len(values):
        raise Rejected("names", f"{what}: {len(names)} names but {len(values)} values")
    if len(set(names)) != len(names):
        raise Rejected("names", f"{what}: duplicate names {names}")
    if set(names) != set(expected):
        raise Rejected("names", f"{what}: names {names} do not match {list(expected)}")
    index = {n: i for i, n in enumerate(names)}
    return finite_vector([values[index[n]] for n in expected], len(expected), what)


def belief_names(belief_dim: int) -> list[str]:
    half = belief_dim // 2
    return [f"b.mean{i}" for i in range(half)] + [f"b.var{i}" for i in range(half)]


@dataclass(frozen=True)
class Layout:
    """How one environment's vectors travel in messages."""

    env: str
    state_names: tuple[str, ...]
    situation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    joints: tuple[str, ...]
    """JointState names of the state message."""
    action_joints: tuple[str, ...]
    """JointState names of the action message (actuated joints, or order channels)."""
    state_kind: str
    """How the state travels (`cogol_ros.envs.adapters.STATE_KINDS`): "angle" (one revolute joint seen as cos,
    sin, velocity), "qpos_qvel" (positions then velocities), "vector"."""
    situation_ranges: tuple[tuple[int, float, float], ...] = ()
    """(channel index, low, high) the env declares for its situation channels (`SITUATION_RANGES`)."""
    situation_circles: tuple[tuple[int, int], ...] = ()
    """(cos index, sin index) pairs that must lie on the unit circle (`UNIT_CIRCLES`), within
    `circle_tolerance`."""
    circle_tolerance: float = 1e-3
    """Largest |radius - 1| of a unit-circle pair (`cogol_ros.data.checks.CIRCLE_TOLERANCE`)."""
    policy_topics: tuple[str, ...] = ("action", "action_cmd")
    """What the policy node publishes (`EnvAdapter.policy_topics`: no action_cmd mirror where the sim publishes
    the orders it placed)."""

    def state_to_joint(self, s: np.ndarray) -> tuple[list[str], list[float], list[float]]:
        """s_t -> (name, position, velocity) of a JointState."""
        s = finite_vector(s, len(self.state_names), "state")
        if self.state_kind == "angle":
            return list(self.joints), [float(np.arctan2(s[1], s[0]))], [float(s[2])]
        if self.state_kind == "qpos_qvel":
            n = len(self.joints)
            return list(self.joints), s[:n].tolist(), s[n:].tolist()
        return list(self.joints), s.tolist(), []

    def joint_to_state(self, names: Sequence[str], position: Sequence[float], velocity: Sequence[float]) -> np.ndarray:
        """A JointState's (name, position, velocity) -> s_t, in the env's channel order."""
        pos = by_name(self.joints, names, position, "state.position")
        if self.state_kind == "vector":
            return pos
        vel = by_name(self.joints, names, velocity, "state.velocity")
        if self.state_kind == "angle":
            return np.array([np.cos(pos[0]), np.sin(pos[0]), vel[0]])
        return np.concatenate([pos, vel])

    def situation_from(self, names: Sequence[str], values: Sequence[float], what: str = "situation") -> np.ndarray:
        """Named situation values in channel order; Rejected "range" for a value outside its declared range."""
        return self.check_situation(by_name(self.situation_names, names, values, what), what)

    def situation_from_raw(self, data: Sequence[float]) -> np.ndarray:
        """The unstamped feed: Float64MultiArray.data in situation-channel order."""
        return self.check_situation(finite_vector(data, len(self.situation_names), "situation_in_raw"),
                                    "situation_in_raw")

    def check_situation(self, c: np.ndarray, what: str = "situation") -> np.ndarray:
        """`c` if every channel is within the range its env declares (the rules `cogol_ros.data.checks`
        applies to situation files), else Rejected "range"."""
        for j, low, high in self.situation_ranges:
            if not low <= c[j] <= high:
                raise Rejected("range", f"{what}: {self.situation_names[j]} = {c[j]!r} is outside [{low:g}, {high:g}]")
        for jc, js in self.situation_circles:
            radius = float(np.hypot(c[jc], c[js]))
            if not abs(radius - 1.0) <= self.circle_tolerance:
                raise Rejected("range", f"{what}: ({self.situation_names[jc]}, {self.situation_names[js]}) = "
                                        f"({c[jc]!r}, {c[js]!r}) is off the unit circle (radius {radius:.6g})")
        return c

    def action_from(self, names: Sequence[str], effort: Sequence[float]) -> np.ndarray:
        return by_name(self.action_joints, names, effort, "action")

    def to_dict(self) -> dict[str, Any]:
        """The layout as JSON-able data (`cogol export` writes it into an export, so a node on the export builds its
        layout without the env's module, MuJoCo or gymnasium); `from_dict` reads it back equal."""
        return {f.name: _listed(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Layout":
        """The layout `to_dict` wrote; a ContractError for data that is not one."""
        names = {f.name for f in fields(cls)}
        try:
            if not names >= set(data) or "env" not in data:
                raise TypeError(f"fields {sorted(set(data) - names)} unknown or env missing")
            return cls(**{k: v if k in ("env", "state_kind", "circle_tolerance") else _tupled(v)
                          for k, v in data.items()})
        except (TypeError, ValueError, AttributeError) as e:
            raise ContractError(f"not a message layout: {e}") from None


def _listed(v: Any) -> Any:
    return [_listed(x) for x in v] if isinstance(v, (tuple, list)) else v


def _tupled(v: Any) -> Any:
    if not isinstance(v, (tuple, list)):
        raise TypeError(f"expected a list, got {v!r}")
    return tuple(_tupled(x) if isinstance(x, (tuple, list)) else x for x in v)


def layout(env: str, **env_kwargs) -> Layout:
    """The message layout of an environment (its spec for these env_kwargs, its adapter's state kind and joint
    names), with the value ranges its situation channels declare."""
    from cogol_ros.data.checks import CIRCLE_TOLERANCE, rules_for

    env, env_kwargs = resolve_env(env, env_kwargs)  # the old spelling: inventory, model=lost_sales
    spec, ad = get_spec(env, **env_kwargs), adapter(env, **env_kwargs)
    rules = rules_for(tuple(spec.situation_names), env)
    return Layout(env, spec.state_names, spec.situation_names, spec.action_names, ad.state_joints(spec),
                  ad.action_joint_names(spec), ad.state_kind, situation_ranges=rules.ranges,
                  situation_circles=rules.circles, circle_tolerance=CIRCLE_TOLERANCE,
                  policy_topics=ad.policy_topics)


def episode_event(event: str, tag: str, stamp: tuple[int, int], **fields: Any) -> str:
    """The JSON payload of an `episode` message."""
    if event not in ("begin", "end"):
        raise ValueError(f"episode event must be begin or end, got {event!r}")
    return json.dumps({"event": event, "episode": tag, "stamp": list(stamp), **fields}, default=_jsonable)


def parse_episode_event(data: str) -> dict[str, Any]:
    try:
        ev = json.loads(data)
    except json.JSONDecodeError as e:
        raise ContractError(f"episode: not JSON: {e}") from e
    if not isinstance(ev, dict) or ev.get("event") not in ("begin", "end") or "episode" not in ev:
        raise ContractError(f"episode: needs event begin|end and an episode tag, got {data[:80]!r}")
    return ev


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating)):
        return o.item()
    raise TypeError(type(o).__name__)

