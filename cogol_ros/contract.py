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
from dataclasses import dataclass
from importlib import resources
from typing import Any, Sequence

import numpy as np

from cogol_ros.envs import get_spec


class ContractError(ValueError):
    """A message that breaks the contract (names, lengths, values, order); the node rejects it."""


class Rejected(ContractError):
    """A message a node does not use, with the `kind` it is counted under on /diagnostics
    (rejected_<topic>_<kind>, see `rejection_kind`)."""

    def __init__(self, kind: str, message: str):
        super().__init__(message)
        self.kind = kind


NS_PER_S = 1_000_000_000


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
    """`values` as a float64 vector of length n, or ContractError naming `what`."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        raise ContractError(f"{what}: empty message")
    if v.size != n:
        raise ContractError(f"{what}: expected {n} values, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ContractError(f"{what}: NaN or Inf in {v.tolist()}")
    return v


def by_name(expected: Sequence[str], names: Sequence[str], values: Sequence[float], what: str) -> np.ndarray:
    """Reorder named values into `expected` order; every expected name exactly once, no strangers."""
    names = list(names)
    if len(names) != len(values):
        raise ContractError(f"{what}: {len(names)} names but {len(values)} values")
    if len(set(names)) != len(names):
        raise ContractError(f"{what}: duplicate names {names}")
    if set(names) != set(expected):
        raise ContractError(f"{what}: names {names} do not match {list(expected)}")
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
    """"angle" (tracking: one revolute joint seen as cos, sin, velocity), "qpos_qvel" (cheetah), "vector"."""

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

    def situation_from(self, names: Sequence[str], values: Sequence[float]) -> np.ndarray:
        return by_name(self.situation_names, names, values, "situation")

    def situation_from_raw(self, data: Sequence[float]) -> np.ndarray:
        """The unstamped feed: Float64MultiArray.data in situation-channel order."""
        return finite_vector(data, len(self.situation_names), "situation_in_raw")

    def action_from(self, names: Sequence[str], effort: Sequence[float]) -> np.ndarray:
        return by_name(self.action_joints, names, effort, "action")


def layout(env: str, **env_kwargs) -> Layout:
    """The message layout of an environment (for inventory it depends on num_skus and lead_time)."""
    spec = get_spec(env, **env_kwargs)
    if env == "tracking":
        return Layout(env, spec.state_names, spec.situation_names, spec.action_names, ("robot",), ("robot",), "angle")
    if env == "cheetah-goal":
        joints = spec.state_names[: len(spec.state_names) // 2]
        return Layout(env, spec.state_names, spec.situation_names, spec.action_names, joints, spec.action_names,
                      "qpos_qvel")
    return Layout(env, spec.state_names, spec.situation_names, spec.action_names, spec.state_names,
                  spec.action_names, "vector")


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


def rejection_kind(values: Sequence[float], n: int, names: Sequence[str] | None = None,
                   expected: Sequence[str] | None = None) -> str:
    """Why the contract refused a vector, read off the message: empty, names, length, nonfinite (or
    invalid: none of these). The kinds name the nodes' `rejected_<topic>_<kind>` diagnostics."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return "empty"
    if names is not None and (len(names) != v.size or sorted(names) != sorted(expected or ())):
        return "names"
    if v.size != n:
        return "length"
    return "nonfinite" if not np.all(np.isfinite(v)) else "invalid"
