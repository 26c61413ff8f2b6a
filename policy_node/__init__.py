"""The belief node and the policy node of cogol-ros (an ament_python-style ROS package).

`policy_node.pairing` holds the ROS-free stamp pairing; `policy_node.belief_node` and
`policy_node.policy_node` are thin rclpy lifecycle adapters over `cogol_ros.learn.policy.Policy` (or a classical
rule of `cogol_ros.inventory.rules`), run by `node_runtime`. Which topics a node pairs follows the agent's
`AgentInput` (its parts), never the algorithm's name. The nodes' parameters are the fields of
`PolicyNodeConfig` and `BeliefNodeConfig` (defaults, descriptions, ranges: one source).
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PolicyNodeConfig:
    """The policy node's parameters."""

    checkpoint: str = ""
    """Policy checkpoint (.safetensors), or its `cogol export` folder or actor.onnx, loaded at configure."""
    backend: str = "auto"
    """Inference runtime: torch (a .safetensors checkpoint), onnx (an export, onnxruntime, no torch) or auto (by
    what checkpoint is)."""
    rule: str = ""
    """An agent with its own memory to act with instead of a checkpoint: a classical rule file (JSON of
    cogol_ros.inventory.rules.save_rule) or a lost-sales hindsight policy (cogol_ros.inventory.agent_files)."""
    input_timeout: float = 0.25
    """Seconds a state waits for its situation (and belief) before it is answered with the safe action."""
    max_pending: int = 32
    """Most incomplete steps held at once; the oldest is evicted beyond it."""
    autostart: bool = True
    """Configure and activate at start (true), or wait unconfigured for `ros2 lifecycle set` (false)."""

    RANGES = {"input_timeout": (0.001, 3600.0), "max_pending": (1, 1_000_000)}

    def __post_init__(self):
        if not isinstance(self.input_timeout, (int, float)) or not math.isfinite(self.input_timeout) \
                or not 0 < self.input_timeout:
            raise ValueError(f"input_timeout must be finite and > 0, got {self.input_timeout!r}")
        if isinstance(self.max_pending, bool) or not isinstance(self.max_pending, int) or self.max_pending < 1:
            raise ValueError(f"max_pending must be an integer >= 1, got {self.max_pending!r}")
        if self.checkpoint and self.rule:
            raise ValueError("give either checkpoint or rule, not both")
        _check_backend(self.backend)

    @classmethod
    def from_params(cls, p: dict) -> "PolicyNodeConfig":
        p = dict(p)
        if isinstance(p.get("input_timeout"), int) and not isinstance(p["input_timeout"], bool):
            p["input_timeout"] = float(p["input_timeout"])
        return cls(**p)


@dataclass(frozen=True)
class BeliefNodeConfig:
    """The belief node's parameters."""

    checkpoint: str = ""
    """Policy checkpoint (.safetensors), or its `cogol export` folder or encoder_step.onnx, whose context
    encoder runs, loaded at configure."""
    backend: str = "auto"
    """Inference runtime: torch (a .safetensors checkpoint), onnx (an export, onnxruntime, no torch) or auto (by
    what checkpoint is)."""
    autostart: bool = True
    """Configure and activate at start (true), or wait unconfigured for `ros2 lifecycle set` (false)."""

    def __post_init__(self):
        _check_backend(self.backend)

    @classmethod
    def from_params(cls, p: dict) -> "BeliefNodeConfig":
        return cls(**p)


def _check_backend(backend: str) -> None:
    from cogol_ros.learn.backends import BACKENDS

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")


def _check_layout(path: str, meta: dict, carried: dict | None = None):
    """The message `Layout` of the agent's env, checked against its description: the one an export carries
    (`carried`, written by `cogol export`: no env module, MuJoCo or gymnasium is imported for it) or else the
    env's own (`cogol_ros.deploy.contract.layout`). A sim whose layout differs from a carried one is refused at
    its begin event (`policy_node.sim_check`)."""
    from cogol_ros.deploy.contract import ContractError, Layout, layout

    if carried is not None:
        try:
            lay = Layout.from_dict(carried)
        except ContractError as e:
            raise ValueError(f"{path}: {e}") from None
        if lay.env != meta["env"]:
            raise ValueError(f"{path}: its message layout is of {lay.env}, its policy of {meta['env']}")
    else:
        lay = layout(meta["env"], **meta.get("env_kwargs", {}))
    for what, names in (("state", lay.state_names), ("situation", lay.situation_names), ("action", lay.action_names)):
        if tuple(meta[f"{what}_names"]) != tuple(names):
            raise ValueError(f"{path}: {what} channels {meta[f'{what}_names']} differ from the "
                             f"{meta['env']} layout {list(names)}")
    return lay


def load_policy(path: str, backend: str = "auto", needs: tuple[str, ...] | None = None):
    """The checkpoint's (or export's) policy on its backend (`cogol_ros.learn.backends`: torch `Policy` or
    onnxruntime `OnnxPolicy`, one thread) and the message `Layout` of its env, or ValueError when they
    disagree (a checkpoint of an env whose channels changed since it was trained)."""
    from cogol_ros.learn import backends

    if not path:
        raise ValueError("parameter checkpoint is required: --ros-args -p checkpoint:=/path/policy.safetensors")
    policy = backends.load(path, backend, threads=1, needs=needs)  # one small network per message
    return policy, _check_layout(path, policy.meta, getattr(policy, "message_layout", None))


def load_agent(checkpoint: str, rule: str, backend: str = "auto"):
    """What the policy node acts with: a checkpoint's `Policy` or the agent of `rule` (a rule file or a hindsight
    policy: cogol_ros.inventory.agent_files), and its message `Layout`."""
    if rule:
        from cogol_ros.inventory.agent_files import load_agent_file

        agent = load_agent_file(rule)
        return agent, _check_layout(rule, agent.meta)
    if not checkpoint:
        raise ValueError("parameter checkpoint (or rule) is required: "
                         "--ros-args -p checkpoint:=/path/policy.safetensors")
    return load_policy(checkpoint, backend, needs=("actor",))


def agent_input(policy):
    """The `AgentInput` of a loaded policy: which parts its input has, hence which topics the nodes pair."""
    from cogol_ros.learn.agent_input import AgentInput

    return getattr(policy, "input", None) or AgentInput.from_meta(policy.meta)
