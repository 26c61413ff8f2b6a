"""Whether a belief or policy node can act for the sim it hears, from the sim's episode begin event (ROS-free).

The sim's begin event names its env and the message layout it runs (`names`: the state's joints, the
situation channels, the action's joints). A node whose checkpoint or rule was made for another env or layout
would reject every message for ever while the sim waits out its action timeout at each step; with this check
it refuses once, with one message naming both sides (`policy_node.belief_node`, `policy_node.policy_node`).
"""
from __future__ import annotations

from typing import Any

from cogol_ros.deploy.contract import ContractError, Rejected, parse_episode_event


def layout_names(lay) -> dict[str, list[str]]:
    """The names a begin event carries, of a message `Layout` (`cogol_ros.deploy.contract.layout`)."""
    return {"state": list(lay.joints), "situation": list(lay.situation_names), "action": list(lay.action_joints)}


def _describe(env: str, names: dict[str, Any]) -> str:
    parts = ", ".join(f"{k} {names[k]}" for k in ("state", "situation", "action") if k in names)
    return f"{env} ({parts})" if parts else str(env)


def sim_mismatch(event: dict[str, Any], source: str, lay) -> str | None:
    """Why a node acting with `source` (a checkpoint or rule file) whose env has the layout `lay` cannot act for
    the sim of the begin `event`, or None when they agree (the env and every name list the event carries; an
    event without `env`, from an older sim, is not judged)."""
    env = event.get("env")
    if env is None:
        return None
    theirs = {k: list(v) for k, v in (event.get("names") or {}).items() if k in ("state", "situation", "action")}
    ours = layout_names(lay)
    if env == lay.env and all(theirs[k] == ours[k] for k in theirs):
        return None
    return (f"the sim runs {_describe(env, theirs)} but {source} is for {_describe(lay.env, ours)}: "
            f"not acting for it (start this node with a checkpoint of the sim's env and layout)")


def check_episode_event(node, data: str, source: str) -> None:
    """A belief or policy node's handling of an episode event (`node` has `_diag`, `layout` and `refuse`): a
    malformed event is counted as rejected; a begin event of a sim this node cannot act for sets the node's
    error and refuses once."""
    try:
        ev = parse_episode_event(data)
    except ContractError as e:
        return node._diag.reject("episode", Rejected("invalid", str(e)))
    reason = sim_mismatch(ev, source, node.layout) if ev["event"] == "begin" else None
    if reason is not None:
        node._diag.error = reason
        node.refuse(reason)
