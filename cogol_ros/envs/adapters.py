"""What deploying an environment needs beyond its CSMDPSpec, in one object per env: its `EnvAdapter`.

Each env module defines `ADAPTER` next to its `SPEC`; `cogol_ros.envs.adapter(name)` returns it. The contract's
message layout, the sim node's extra topics, the stack's extra nodes, `cogol report`'s env section, `cogol eval`'s
table and `cogol demo`'s part read it, so none of them branches on an env's name: a new env is its module (spec,
process, plant, adapter) and its registration (`cogol_ros.envs.register_env`).

The deploy-side pieces an adapter names (a report section, an evaluation table, a demo) are "module:attribute"
strings, loaded only when used (`load`), as gymnasium's entry points are: the env module stays importable
without matplotlib, ROS or the CLI.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np

if TYPE_CHECKING:  # annotations only: csmdp imports gymnasium, which a node on an export does without
    from cogol_ros.envs.csmdp import CSMDPSpec

LOOP_TOPICS = ("state", "situation", "action", "reward", "episode")
"""The control loop's own topics, every env's (msgs_doc/contract.yaml)."""
STATE_KINDS = ("angle", "qpos_qvel", "vector")
"""How a state travels in a JointState: one revolute joint seen as (cos, sin, velocity) ("angle"), joint
positions then velocities ("qpos_qvel"), or every channel a named position ("vector")."""


@dataclass(frozen=True)
class StepTopic:
    """A topic the sim publishes after each step beside `reward`, stamped like it (inventory: `action_cmd`, the
    order placed; `warehouse`, the day's per-SKU terms). Its type and QoS are the contract's (msgs_doc)."""

    topic: str
    values: Callable[[Mapping[str, np.ndarray], np.ndarray], np.ndarray]
    """(the step's `info` of one env, name -> array with the env axis removed; the state after the step) -> the
    message's values."""
    names: Callable[[CSMDPSpec], tuple[str, ...]] | None = None
    """The channel names of a JointState message for a spec; None: a Float64MultiArray (values only)."""


@dataclass(frozen=True)
class Monitor:
    """A node the stack runs beside the loop for this env (inventory: `kpi_node`), with the env and env_kwargs
    parameters."""

    name: str
    package: str
    executable: str
    listens: tuple[str, ...]
    """Sim topics it subscribes: the sim waits for it there before its first step."""
    publishes: tuple[str, ...] = ()
    """Its own topics, recorded with the run."""


@dataclass(frozen=True)
class KPI:
    """One figure of an episode that `cogol report` prints beside the return."""

    name: str
    """Key in the report episode's `kpis`."""
    label: str
    fmt: str = ".3f"


@dataclass(frozen=True)
class EnvAdapter:
    """What the contract, the nodes, the stack and the CLI need to know about one env."""

    state_kind: str = "vector"
    """One of STATE_KINDS."""
    joints: tuple[str, ...] = ()
    """JointState names of the state; (): the state names ("vector") or their first half ("qpos_qvel")."""
    action_joints: tuple[str, ...] = ()
    """JointState names of the action; (): the action names."""
    step_topics: tuple[StepTopic, ...] = ()
    """Topics the sim publishes after each step beside reward, in publishing order. A sim that publishes
    `action_cmd` itself (the order it placed) keeps the policy node from mirroring its action there."""
    monitors: tuple[Monitor, ...] = ()
    kwargs_from_names: Callable[[tuple | None, tuple | None, tuple | None], dict[str, Any] | None] | None = None
    """(state joints, situation names, action joints of a recording, each None where absent) -> the env_kwargs
    they imply, or None when they are not this env's; None: they must be the default spec's (`cogol report`)."""
    kpis: tuple[KPI, ...] = ()
    """The figures `cogol report` prints per episode (from its report section's `kpis`)."""
    report_section: str = ""
    """"module:Class" of its section of `cogol report` (`cogol_ros.deploy.report.ReportSection`); "": none."""
    evaluation: str = ""
    """"module:function" of its `cogol eval` table, (policy, z_rows, episodes, seed, env_kwargs) -> (result dict,
    table text); "": per-z returns (`cogol_ros.learn.evaluate`)."""
    demo: str = ""
    """"module:function" of its part of `cogol demo` (called with a `cogol_bringup.demo.DemoConfig`); "": none."""
    transition_quantities: Callable[[np.ndarray, np.ndarray, float], dict[str, np.ndarray]] | None = None
    """(situations c (N, dc), next situations c' (N, dc), the spec's dt) -> {quantity: values over the N transitions}:
    what `lab.checks.relabel_check` compares between relabelling's imagined c' and the test process's own
    (tracking: the target's speed); None: the env has no relabel check."""
    level_channels: Callable[[CSMDPSpec], int] | None = None
    """How many leading situation channels are levels whose decoder mean the relabel check also compares with the
    process's conditional mean (inventory: the per-SKU demands); None: none."""

    def __post_init__(self):
        if self.state_kind not in STATE_KINDS:
            raise ValueError(f"EnvAdapter.state_kind must be one of {STATE_KINDS}, got {self.state_kind!r}")
        if self.state_kind == "angle" and len(self.joints) != 1:
            raise ValueError("EnvAdapter: an 'angle' state is one revolute joint: give its name in joints")
        names = [t.topic for t in self.step_topics]
        if len(set(names)) != len(names) or set(LOOP_TOPICS) & set(names):
            raise ValueError(f"EnvAdapter.step_topics must be distinct topics beside the loop's own, got {names}")
        for m in self.monitors:
            if not set(m.listens) <= {"state", "situation", "reward", "episode", *names}:
                raise ValueError(f"EnvAdapter: monitor {m.name} listens to {m.listens}, not all the sim's topics")
        for path in (self.report_section, self.evaluation, self.demo):
            if path and ":" not in path:
                raise ValueError(f"EnvAdapter: {path!r} is not a 'module:attribute' reference")

    @property
    def step_topic_names(self) -> tuple[str, ...]:
        return tuple(t.topic for t in self.step_topics)

    @property
    def policy_topics(self) -> tuple[str, ...]:
        """What the policy node publishes: `action`, and its mirror `action_cmd` unless the sim publishes that."""
        return ("action",) if "action_cmd" in self.step_topic_names else ("action", "action_cmd")

    def state_joints(self, spec: CSMDPSpec) -> tuple[str, ...]:
        if self.joints:
            return self.joints
        names = tuple(spec.state_names)
        return names[:len(names) // 2] if self.state_kind == "qpos_qvel" else names

    def action_joint_names(self, spec: CSMDPSpec) -> tuple[str, ...]:
        return self.action_joints or tuple(spec.action_names)


def load(path: str) -> Any:
    """The attribute a "module:attribute" reference names."""
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except AttributeError:
        raise ValueError(f"{path}: module {module} has no {attr}") from None
