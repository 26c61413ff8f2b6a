"""The belief node and the policy node of cogol-ros (an ament_python-style ROS package).

`policy_node.pairing` holds the ROS-free stamp pairing; `policy_node.belief_node` and
`policy_node.policy_node` are thin rclpy lifecycle adapters over `cogol_ros.learn.policy.Policy` (or an agent with
its own memory: `cogol_ros.inventory.agent_files`), run by `node_runtime`. One parameter, `agent`, names the file
a node acts with; `load_agent` loads it by its kind (`agent_kind`). Which topics a node pairs follows the agent's
`AgentInput` (its parts), never the algorithm's name. The nodes' parameters are the fields of
`PolicyNodeConfig` and `BeliefNodeConfig` (defaults, descriptions, ranges: one source).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

MISSING_AGENT = "parameter agent is required: --ros-args -p agent:=FILE (a policy checkpoint, its export or a rule file)"
"""What a node without an agent says, in one line."""


def _resolve_agent(cfg, aliases: tuple[str, ...]) -> None:
    """`cfg.agent` from a deprecated alias (`checkpoint`, `rule`) where only that was given; the alias's name is
    kept as `cfg.alias` (for the node's one warning) and the alias field cleared, so a config of `checkpoint:=X`
    equals one of `agent:=X`. `agent` with an alias, or two aliases, is a ValueError saying to give agent alone."""
    given = [a for a in aliases if getattr(cfg, a)]
    if given and (cfg.agent or len(given) > 1):
        names = (["agent"] if cfg.agent else []) + given
        what = "is its deprecated alias" if len(aliases) == 1 else "are its deprecated aliases"
        raise ValueError(f"give the agent once, as agent:=FILE: {', '.join(names[:-1])} and {names[-1]} were given "
                         f"({', '.join(aliases)} {what})")
    object.__setattr__(cfg, "alias", given[0] if given else None)
    if given:
        object.__setattr__(cfg, "agent", getattr(cfg, given[0]))
        object.__setattr__(cfg, given[0], "")


def deprecation(cfg) -> str | None:
    """The one warning a node logs when its agent came by a deprecated alias, else None."""
    if getattr(cfg, "alias", None) is None:
        return None
    return f"parameter {cfg.alias} is deprecated: give -p agent:={cfg.agent} (the file the node acts with, by its kind)"


@dataclass(frozen=True)
class PolicyNodeConfig:
    """The policy node's parameters."""

    agent: str = ""
    """The file the node acts with, by its kind (`agent_kind`): a policy checkpoint (.safetensors), its `cogol
    export` folder or actor.onnx (run on `backend`), or an agent with its own memory: a rule file (.json) or a
    (scaled-)hindsight policy checkpoint (cogol_ros.inventory.agent_files). Loaded at configure."""
    backend: str = "auto"
    """Inference runtime of a policy checkpoint: torch (a .safetensors checkpoint), onnx (an export on onnxruntime, no
    torch), numpy (an export on numpy alone, ~30 MB less resident) or auto (torch for a checkpoint; for an export onnx
    where onnxruntime is installed, else numpy)."""
    input_timeout: float = 0.25
    """Seconds a state waits for its situation (and belief) before it is answered with the safe action."""
    max_pending: int = 32
    """Most incomplete steps held at once; the oldest is evicted beyond it."""
    autostart: bool = True
    """Configure and activate at start (true), or wait unconfigured for `ros2 lifecycle set` (false)."""
    checkpoint: str = ""
    """Deprecated alias of agent (a policy checkpoint): give agent."""
    rule: str = ""
    """Deprecated alias of agent (a rule file or hindsight policy): give agent."""

    RANGES = {"input_timeout": (0.001, 3600.0), "max_pending": (1, 1_000_000)}
    ALIASES = ("checkpoint", "rule")

    def __post_init__(self):
        if not isinstance(self.input_timeout, (int, float)) or not math.isfinite(self.input_timeout) \
                or not 0 < self.input_timeout:
            raise ValueError(f"input_timeout must be finite and > 0, got {self.input_timeout!r}")
        if isinstance(self.max_pending, bool) or not isinstance(self.max_pending, int) or self.max_pending < 1:
            raise ValueError(f"max_pending must be an integer >= 1, got {self.max_pending!r}")
        _resolve_agent(self, self.ALIASES)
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

    agent: str = ""
    """The policy checkpoint (.safetensors), its `cogol export` folder or encoder_step.onnx, whose context encoder
    runs: the policy node's agent (an agent with its own memory, a rule file, has no belief node). Loaded at
    configure."""
    backend: str = "auto"
    """Inference runtime: torch (a .safetensors checkpoint), onnx (an export on onnxruntime, no torch), numpy (an
    export on numpy alone, ~30 MB less resident) or auto (torch for a checkpoint; for an export onnx where
    onnxruntime is installed, else numpy)."""
    autostart: bool = True
    """Configure and activate at start (true), or wait unconfigured for `ros2 lifecycle set` (false)."""
    checkpoint: str = ""
    """Deprecated alias of agent: give agent."""

    ALIASES = ("checkpoint",)

    def __post_init__(self):
        _resolve_agent(self, self.ALIASES)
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
    """The checkpoint's (or export's) policy on its backend (`cogol_ros.learn.backends`: torch `Policy`,
    onnxruntime `OnnxPolicy` or numpy `NumpyPolicy`, one thread) and the message `Layout` of its env, or ValueError when they
    disagree (a checkpoint of an env whose channels changed since it was trained)."""
    from cogol_ros.learn import backends

    if not path:
        raise ValueError(MISSING_AGENT)
    policy = backends.load(path, backend, threads=1, needs=needs)  # one small network per message
    return policy, _check_layout(path, policy.meta, getattr(policy, "message_layout", None))


def agent_kind(path: str) -> str:
    """What kind of agent a file is: "rule" (it keeps its own memory and is stepped: a rule file, .json, or a
    checkpoint of a kind in `agent_files.AGENT_KINDS`; read from its header, no torch) or "policy" (a policy
    checkpoint or its export: a `Policy` that acts on the paired inputs)."""
    from cogol_ros.inventory.agent_files import is_agent_file

    return "rule" if is_agent_file(path) else "policy"


def load_agent(path: str, backend: str = "auto"):
    """What the policy node acts with, by the file's kind (`agent_kind`): the agent of a rule file or hindsight
    policy (cogol_ros.inventory.agent_files), else the checkpoint's (or export's) `Policy` on `backend`; and its
    message `Layout`. An empty path is the one-line ValueError `MISSING_AGENT`."""
    if not path:
        raise ValueError(MISSING_AGENT)
    if agent_kind(path) == "rule":
        from cogol_ros.inventory.agent_files import load_agent_file

        agent = load_agent_file(path)
        return agent, _check_layout(path, agent.meta)
    return load_policy(path, backend, needs=("actor",))


def agent_input(policy):
    """The `AgentInput` of a loaded policy: which parts its input has, hence which topics the nodes pair."""
    from cogol_ros.learn.agent_input import AgentInput

    return getattr(policy, "input", None) or AgentInput.from_meta(policy.meta)
