"""What an agent's file header says of its env, shared by every agent (rules, hindsight policies): its own module,
so that the agents import it and `agent_files`, which reads the agents, imports them (no ring between them)."""
from __future__ import annotations

from typing import Any


def spec_meta(spec, env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """What a policy file's header says of an agent's env (the fields `_check_layout` and the stack read): the
    env, its kwargs, the channel names and the action bounds of `spec`."""
    return {"env": spec.name, "env_kwargs": dict(env_kwargs), "state_names": list(spec.state_names),
            "situation_names": list(spec.situation_names), "action_names": list(spec.action_names),
            "z_names": list(spec.z_names), "action_low": list(spec.action_low), "action_high": list(spec.action_high)}


def situational_input(spec):
    """The `AgentInput` of an agent acting on (s, c) of `spec` (a rule, or a policy with its own belief inside)."""
    from cogol_ros.learn.agent_input import AgentInput

    return AgentInput.build("situational", spec.state_names, spec.situation_names, spec.z_names)
