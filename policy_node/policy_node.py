"""The policy node: the deterministic action for each step's (s_t, c_t, b_t), paired by exact stamp.

A managed (lifecycle) node. Configure loads its `agent` by the file's kind (`policy_node.load_agent`: a policy
checkpoint or its export, or an agent with its own memory, a rule file or hindsight policy, stepped and reset per
episode); activate subscribes one topic per part of its input (`AgentInput.topics`: `situation`
and, for an input with a belief, `belief`) and, once those have publishers (see `_on_gate`), advertises
`action`/`action_cmd` and subscribes `state`: a sim waiting for a state subscriber and an action publisher
waits for an *active* policy. Deactivate and cleanup undo that. With `autostart` (default) it comes up
active by itself. The first actions are held until the action's subscribers are matched
(`wait_for:="action:N"`, and every one the graph shows: `node_runtime.startup`), so the sim and a recorder
hear the first one although `action` is volatile. A sim whose begin event (`episode`) names another env or
layout than the agent's is refused with one message (`policy_node.sim_check`): the node
deactivates.

As soon as every part of a stamp is in (`policy_node.pairing`) it publishes `action` (JointState effort,
header = the state's) and its mirror `action_cmd` (Float64MultiArray; not for inventory, where the sim
publishes the order it placed on `action_cmd`: a warehouse system receives orders, not targets). A state
that waits `input_timeout` seconds for its partners is answered with the safe action, and so is a step
whose action comes out non-finite or invalid: no NaN ever reaches an actuator. A safe action's frame_id
is the episode tag with `|safe:<reason>` (timeout, nonfinite, invalid), so the sim counts it as the
policy's safe action.

    python -m policy_node.policy_node --ros-args -p agent:=/path/policy.safetensors -p input_timeout:=0.25

`checkpoint:=` and `rule:=` are still read, as deprecated aliases of `agent:=` (one warning at start); either with
`agent:=` is a start error.
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import dataclasses
import time

import numpy as np

from cogol_ros.deploy.contract import Rejected, belief_names, by_name, safe_tag
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import LOG_THROTTLE_S, Diagnostics
from node_runtime.managed import ManagedNode
from node_runtime.cdr import JointStateCodec, float64_array
from node_runtime.messages import JointStateReader
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import MatchedPublisher, WaitLog, parse_wait_for
from policy_node import PolicyNodeConfig, agent_input, agent_kind, deprecation, load_agent
from policy_node.pairing import PairerConfig, StampPairer
from policy_node.sim_check import check_episode_event

LIVE = {"input_timeout": "at once (the next state that waits)", "agent": "at the next configure",
        "backend": "at the next configure"}
WAIT_FOR_DOC = ("Subscriber counts of the outputs to wait for before the first action goes out, e.g. 'action:2' "
                "(the sim and a recorder); a belief entry (the belief node's, in a composed agent) is skipped.")


LOCAL_PARTS = ("situation", "belief")
"""The parts a composed agent's belief node hands over in the process (`local_belief`)."""


class PolicyNode(ManagedNode):
    def __init__(self, local_belief: bool = False, **node_kwargs):
        """`local_belief`: the belief and its situation come from a belief node in this process (`offer_belief`,
        see `policy_node.agent`) instead of the `belief` and `situation` topics: one subscription, message
        conversion and check of c_t fewer per step on the loop's critical path."""
        super().__init__("policy_node", **node_kwargs)
        self.local_belief = local_belief
        self.cfg = declare_config(self, PolicyNodeConfig, live=LIVE, apply=self._apply,
                                  extra={"wait_for": ("", WAIT_FOR_DOC)})
        if deprecation(self.cfg):
            self.get_logger().warning(deprecation(self.cfg))
        self._want = parse_wait_for(self.get_parameter("wait_for").value, ("action", "action_cmd"), ("belief",))
        self._diag = Diagnostics(self, "policy")
        self._diag.values["lifecycle"] = "unconfigured"
        self.policy = self.layout = self.input = self.pairer = None
        self._subs, self._pubs, self._gate, self._timer, self._events = [], {}, None, None, None
        self._gate_wait = WaitLog(self.get_logger(), "acting")
        self.autostart()

    # -- lifecycle -------------------------------------------------------------------------------
    def _configure(self):
        cfg = self.cfg
        self.policy, self.layout = load_agent(cfg.agent, cfg.backend)
        self._is_rule = agent_kind(cfg.agent) == "rule"
        self._diag.values["backend"] = "rule" if self._is_rule else self.policy.backend
        self.input = agent_input(self.policy)
        if not self.input.deployable:
            missing = [n for n in self.input.part_names if n not in self.input.topics]
            raise ValueError(f"{cfg.agent}: a {self.input.algo!r} policy acts on "
                             f"{', '.join(missing)}, which no topic carries: it is not deployable")
        self._rule_tag = None
        self.pairer = StampPairer(PairerConfig(self.input.topics, cfg.input_timeout, cfg.max_pending),
                                  counts=self._diag.counters)
        self._belief_names = belief_names(self.input.dim_of("belief")) if self.input.has("belief") else []
        self._safe = np.asarray(self.policy.safe_action, dtype=np.float64)
        # the control loop's messages as bytes, packed and read without message objects (node_runtime.cdr)
        self._action = JointStateCodec(self.layout.action_joints)
        self._read = {"state": JointStateReader(self.layout.joints),
                      "situation": JointStateReader(self.layout.situation_names),
                      "belief": JointStateReader(self._belief_names)}

    def _activate(self):
        parts = self.input.topics  # the state first: it times out, and the action copies its header
        topics = [t for t in parts[1:] if not (self.local_belief and t in LOCAL_PARTS)]
        self._diag.error = None
        self._subs = [self.create_subscription(msg_type(t), t, getattr(self, f"_on_{t}"), subscriber_qos(t),
                                               event_callbacks=self._diag.lost_events(t), raw=True) for t in topics]
        self._events = self.create_subscription(msg_type("episode"), "episode", self._on_episode, qos("episode"))
        self._timer = self.create_timer(self.pairer.cfg.timeout / 4, self._on_tick)
        self._gate = self.create_timer(0.05, self._on_gate)

    def _deactivate(self):
        for timer in (self._gate, self._timer):
            if timer is not None:
                self.destroy_timer(timer)
        for sub in self._subs + ([self._events] if self._events is not None else []):
            self.destroy_subscription(sub)
        for pub in self._pubs.values():
            pub.destroy()
        self._subs, self._pubs, self._gate, self._timer, self._events = [], {}, None, None, None
        self.pairer = StampPairer(self.pairer.cfg, counts=self._diag.counters)  # a later activate starts afresh

    def _cleanup(self):
        self.policy = self.layout = self.input = self.pairer = None

    def _lifecycle_changed(self, label: str):
        self._diag.values["lifecycle"] = label

    def _apply(self, cfg: PolicyNodeConfig):
        timeout_changed = cfg.input_timeout != self.cfg.input_timeout
        self.cfg = cfg
        if timeout_changed and self.pairer is not None:
            self.pairer.cfg = dataclasses.replace(self.pairer.cfg, timeout=cfg.input_timeout)
            if self._timer is not None:
                self.destroy_timer(self._timer)
                self._timer = self.create_timer(cfg.input_timeout / 4, self._on_tick)

    def _on_gate(self):
        """A sim starts once it sees a policy (a state subscriber, an action publisher), so the policy
        shows itself only when its other inputs have publishers: no c_1 or b_1 goes out unheard."""
        if self._gate is None:  # a tick queued before the gate closed (EventsExecutor: a blocked executor, e.g.
            return              # the belief node loading torch in this process, queues several): open once only
        waiting = [s.topic_name for s in self._subs if s.get_publisher_count() == 0]
        if waiting:
            return self._gate_wait.waiting(f"publishers of {', '.join(waiting)}")
        self.destroy_timer(self._gate)
        self._gate = None
        self._gate_wait.done()
        outputs = self.layout.policy_topics  # no action_cmd mirror where the sim publishes the orders
        self._pubs = {t: MatchedPublisher(self, msg_type(t), t, qos(t), self._want.get(t, 0)) for t in outputs}
        self._subs.append(self.create_subscription(msg_type("state"), "state", self._on_state, subscriber_qos("state"),
                                                   event_callbacks=self._diag.lost_events("state"), raw=True))

    def _on_episode(self, msg):
        check_episode_event(self, msg.data, self.cfg.agent)

    # -- messages in -----------------------------------------------------------------------------
    def _on_state(self, data: bytes):
        now = time.perf_counter()
        names, h, position, velocity, _ = self._read["state"].read(data)
        try:
            s = self.layout.joint_to_state(names, position, velocity)
        except Rejected as e:
            return self._diag.reject("state", e)
        self._offer("state", h, (s, h), now)

    def _on_situation(self, data: bytes):
        now = time.perf_counter()
        names, h, position, _, _ = self._read["situation"].read(data)
        try:
            v = self.layout.situation_from(names, position)
        except Rejected as e:
            return self._diag.reject("situation", e)
        self._offer("situation", h, v, now)

    def _on_belief(self, data: bytes):
        now = time.perf_counter()
        names, h, position, _, _ = self._read["belief"].read(data)
        try:
            v = by_name(self._belief_names, names, position, "belief")
        except Rejected as e:
            return self._diag.reject("belief", e)
        self._offer("belief", h, v, now)

    def offer_belief(self, header, b, c) -> None:
        """A belief b_t computed in this process (by a belief node beside it) from the situation c_t of `header`
        (a `node_runtime.cdr.Stamped`)."""
        if self.active and self.pairer is not None:
            now = time.perf_counter()
            self._offer("situation", header, c, now)
            self._offer("belief", header, b, now)

    def _offer(self, part: str, header, value, now: float):
        try:
            answer = self.pairer.offer(part, header.stamp, header.frame_id, value, now)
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
    def _act(self, answer):
        """The policy's action for a complete step (a rule keeps memory: reset on a new episode tag)."""
        s, _ = answer.parts["state"]
        others = {part: v for part, v in answer.parts.items() if part != "state"}  # by part name
        if self._is_rule:
            if answer.tag != self._rule_tag:
                self.policy.reset()
                self._rule_tag = answer.tag
            return self.policy.step(s, **others)[0]
        return self.policy.act_from(s, **others)[0]

    def _answer(self, answer):
        _, header = answer.parts["state"]
        effort, reason = self._safe, "timeout" if answer.timed_out else None
        if not answer.timed_out:
            try:
                effort = self._act(answer)
            except FloatingPointError as e:  # the policy's output is non-finite
                effort, reason = self._safe, self._unsafe("nonfinite", e)
            except ValueError as e:  # inputs finite in float64 but not in the network's float32
                effort, reason = self._safe, self._unsafe("invalid", e)
        tag = header.frame_id
        if reason is not None:  # the sim counts the policy's safe actions by this mark
            tag = safe_tag(tag, reason)
            self._diag.count("safe_actions")
        self._pubs["action"].publish(self._action.pack(header.stamp, tag, effort=effort))
        if "action_cmd" in self._pubs:
            self._pubs["action_cmd"].publish(float64_array(effort))
        self._diag.count("msgs_action")
        if not answer.timed_out:  # a timeout's wait is no inference latency
            self._diag.latency.add(time.perf_counter() - answer.state_time)

    def _unsafe(self, kind: str, e: Exception) -> str:
        self._diag.problem(f"safe_actions_{kind}", f"safe action instead of the policy's ({kind}): {e}")
        return kind



def main(args=None):
    run_node("policy_node", PolicyNode, args, start_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    main()
