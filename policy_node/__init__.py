"""The belief node and the policy node of cogol-ros (an ament_python-style ROS package).

`policy_node.pairing` holds the ROS-free stamp pairing; `policy_node.belief_node` and
`policy_node.policy_node` are thin rclpy adapters over `cogol_ros.policy.Policy`, run by `node_runtime`.
Which topics a node pairs follows the checkpoint's `AgentInput` (its parts), never the algorithm's name.
"""
from __future__ import annotations


def load_policy(path: str):
    """The checkpoint's `Policy` and the message `Layout` of its env, or ValueError when they disagree
    (a checkpoint of an env whose channels changed since it was trained)."""
    from cogol_ros.contract import layout
    from cogol_ros.policy import Policy

    if not path:
        raise ValueError("parameter checkpoint is required: --ros-args -p checkpoint:=/path/policy.safetensors")
    policy = Policy.load(path)
    lay = layout(policy.meta["env"], **policy.meta.get("env_kwargs", {}))
    for what, names in (("state", lay.state_names), ("situation", lay.situation_names), ("action", lay.action_names)):
        if tuple(policy.meta[f"{what}_names"]) != tuple(names):
            raise ValueError(f"{path}: {what} channels {policy.meta[f'{what}_names']} differ from the "
                             f"{policy.meta['env']} layout {list(names)}")
    return policy, lay


def agent_input(policy):
    """The `AgentInput` of a loaded policy: which parts its input has, hence which topics the nodes pair."""
    from cogol_ros.agent_input import AgentInput

    return getattr(policy, "input", None) or AgentInput.from_meta(policy.meta)
