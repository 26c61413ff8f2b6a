"""The belief node and the policy node in one process (`ros2 run policy_node agent`): the same two managed
nodes, on one executor, with the belief handed from one to the other in the process instead of over DDS.

Both keep their names, parameters, lifecycle and diagnostics (`ros2 lifecycle set /ns/belief_node ...`
still works on each), the belief is still published on `belief` (for a recorder), and the policy node
pairs it by stamp exactly as from the topic, so a lockstep rollout is the same. What changes is the loop:
one DDS hop (belief -> policy) and one wake of the policy process fewer per step. Parameters given on the
command line (`-p agent:=...`) reach both nodes; each takes the ones it declares (`wait_for:="belief:1,action:2"`:
each node the entries of its own outputs).

    python -m policy_node.agent --ros-args -p agent:=/path/policy.safetensors -p input_timeout:=0.25
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

from node_runtime.process import run_node
from policy_node.belief_node import BeliefNode
from policy_node.policy_node import PolicyNode


def make_agent(**node_kwargs) -> list:
    """[belief node, policy node], the belief node handing each belief to the policy node."""
    policy = PolicyNode(local_belief=True, **node_kwargs)
    belief = BeliefNode(**node_kwargs)
    belief.on_belief = policy.offer_belief
    return [belief, policy]


def main(args=None):
    run_node("agent", make_agent, args, start_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    main()
