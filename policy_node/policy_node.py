"""The policy node: the deterministic action for each step's (s_t, c_t, b_t), paired by exact stamp.

It subscribes one topic per part of the checkpoint's input (`AgentInput.topics`: `state`, `situation`
and, for an input with a belief, `belief`); as soon as every part of a stamp is in
(`policy_node.pairing`) it publishes `action` (JointState effort, header = the state's) and
its mirror `action_cmd` (Float64MultiArray). A state that waits `input_timeout` seconds for its
partners is answered with the checkpoint's safe action (counted as a timeout), and so is a step whose
action comes out non-finite: no NaN ever reaches an actuator. Latency is state arrival to publish
(of the actions the policy computed). The node subscribes `state` and advertises `action` only once its
other inputs have publishers (see `_on_gate`).

    python -m policy_node.policy_node --ros-args -p checkpoint:=/path/policy.safetensors -p input_timeout:=0.25
"""
from __future__ import annotations

import time

import torch
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from cogol_ros.contract import ContractError, Rejected, belief_names, by_name, rejection_kind
from msgs_doc.ros import msg_type, qos
from node_runtime.diagnostics import LOG_THROTTLE_S, Diagnostics
from node_runtime.messages import doubles, stamp_ns
from node_runtime.process import run_node
from policy_node import agent_input, load_policy
from policy_node.pairing import PairerConfig, StampPairer

PARAMS = {"checkpoint": "", "input_timeout": 0.25, "max_pending": 32}


class PolicyNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("policy_node", **node_kwargs)
        dynamic = ParameterDescriptor(dynamic_typing=True)  # input_timeout:=1 is an int on the command line
        p = {k: self.declare_parameter(k, v, dynamic).value for k, v in PARAMS.items()}
        self.policy, self.layout = load_policy(p["checkpoint"])
        self.input = agent_input(self.policy)
        if not self.input.deployable:
            missing = [n for n in self.input.part_names if n not in self.input.topics]
            raise ValueError(f"{p['checkpoint']}: a {self.input.algo!r} policy acts on {', '.join(missing)}, "
                             "which no topic carries: it is not deployable")
        parts = self.input.topics  # the state first: it times out, and the action copies its header
        self._diag = Diagnostics(self, "policy")
        self.pairer = StampPairer(PairerConfig(parts, float(p["input_timeout"]), p["max_pending"]),
                                  counts=self._diag.counters)
        self._belief_names = belief_names(self.input.dim_of("belief"))
        self._safe = doubles(self.policy.safe_action)
        self._action = msg_type("action")(name=list(self.layout.action_joints))  # reused: publish copies it
        self._cmd = msg_type("action_cmd")()
        self._pubs: dict = {}
        self._subs = [self.create_subscription(msg_type(t), t, getattr(self, f"_on_{t}"), qos(t)) for t in parts[1:]]
        self._timer = self.create_timer(self.pairer.cfg.timeout / 4, self._on_tick)
        self._gate = self.create_timer(0.05, self._on_gate)

    def _on_gate(self):
        """A sim starts once it sees a policy (a state subscriber, an action publisher), so the policy
        shows itself only when its other inputs have publishers: no c_1 or b_1 goes out unheard."""
        waiting = [s.topic_name for s in self._subs if s.get_publisher_count() == 0]
        if waiting:
            return self.get_logger().warning(f"waiting for publishers of {', '.join(waiting)} before acting",
                                             throttle_duration_sec=LOG_THROTTLE_S)
        self.destroy_timer(self._gate)
        self._open()

    def _open(self):
        """Advertise the action and take states: from now on the sim may count on this policy."""
        self._pubs = {t: self.create_publisher(msg_type(t), t, qos(t)) for t in ("action", "action_cmd")}
        self.create_subscription(msg_type("state"), "state", self._on_state, qos("state"))

    # -- messages in -----------------------------------------------------------------------------
    def _on_state(self, msg):
        now = time.perf_counter()
        lay = self.layout
        try:
            s = lay.joint_to_state(msg.name, msg.position, msg.velocity)
        except ContractError as e:
            kind = rejection_kind(msg.position, len(lay.joints), msg.name, lay.joints)
            if kind == "invalid" and lay.state_kind != "vector":
                kind = rejection_kind(msg.velocity, len(lay.joints), msg.name, lay.joints)
            return self._diag.reject("state", Rejected(kind, str(e)))
        self._offer("state", msg.header, (s, msg.header), now)

    def _on_situation(self, msg):
        self._on_named("situation", msg, self.layout.situation_names)

    def _on_belief(self, msg):
        self._on_named("belief", msg, self._belief_names)

    def _on_named(self, part: str, msg, names):
        """A situation or belief: JointState position by name, in the order the policy reads it."""
        now = time.perf_counter()
        try:
            v = by_name(names, msg.name, msg.position, part)
        except ContractError as e:
            return self._diag.reject(part, Rejected(rejection_kind(msg.position, len(names), msg.name, names), str(e)))
        self._offer(part, msg.header, v, now)

    def _offer(self, part: str, header, value, now: float):
        try:
            answer = self.pairer.offer(part, stamp_ns(header), header.frame_id, value, now)
        except Rejected as e:
            return self._diag.reject(part, e)
        self._diag.count(f"msgs_{part}")
        if answer is not None:
            self._answer(answer)

    def _on_tick(self):
        for answer in self.pairer.expire(time.perf_counter()):
            self.get_logger().warning(f"no {', '.join(answer.missing)} for step {answer.stamp} ns of {answer.tag!r} "
                                      f"within {self.pairer.cfg.timeout} s: safe action",
                                      throttle_duration_sec=LOG_THROTTLE_S)
            self._answer(answer)

    # -- the action ------------------------------------------------------------------------------
    def _answer(self, answer):
        s, header = answer.parts["state"]
        effort = self._safe
        if not answer.timed_out:
            try:
                others = {part: v for part, v in answer.parts.items() if part != "state"}  # by part name
                effort = doubles(self.policy.act_from(s, **others)[0])
            except FloatingPointError as e:  # the policy's output is non-finite
                self._unsafe("nonfinite", e)
            except ValueError as e:  # inputs finite in float64 but not in the network's float32
                self._unsafe("invalid", e)
        action, cmd = self._action, self._cmd
        action.header = header
        action.effort = effort
        cmd.data = effort
        self._pubs["action"].publish(action)
        self._pubs["action_cmd"].publish(cmd)
        self._diag.count("msgs_action")
        if not answer.timed_out:  # a timeout's wait is no inference latency
            self._diag.latency.add(time.perf_counter() - answer.state_time)

    def _unsafe(self, kind: str, e: Exception):
        self._diag.problem(f"safe_actions_{kind}", f"safe action instead of the policy's ({kind}): {e}")


def main(args=None):
    torch.set_num_threads(1)  # one small network per message: more threads only contend with the other nodes
    run_node("policy_node", PolicyNode, args, start_errors=(ValueError, TypeError))


if __name__ == "__main__":
    main()
