"""The belief node: the context encoder run on the situation stream, one GRU step per message.

A managed (lifecycle) node: configure loads its `agent` (a policy checkpoint or its export), activate subscribes
`situation` and `episode` and, once a situation publisher is matched, advertises `belief` (see `_on_gate`);
deactivate and cleanup undo that. With `autostart` (default) it comes up active by itself. The first beliefs are
held until the belief's subscribers are matched (`wait_for:="belief:N"`, and every one the graph shows:
`node_runtime.startup`), so the policy and a recorder hear the first one although `belief` is volatile. A sim
whose begin event names another env or layout than the agent's is refused with one message
(`policy_node.sim_check`): the node deactivates.

Each accepted `situation` c_t yields `belief` b_t = q(z | c_1:t) (names b.mean*, b.var*, position =
values) with the situation's header (stamp and episode tag), so the policy node pairs it with s_t and
c_t exactly. The belief forgets its history when the episode tag (header.frame_id) changes. Bad
messages (NaN, wrong names or length, empty, values outside the channels' declared ranges, a repeated
or older stamp within an episode) are rejected before they touch the belief: counted, logged at a
limited rate, the node keeps running.

    python -m policy_node.belief_node --ros-args -p agent:=/path/policy.safetensors

A checkpoint without a belief (situational, oracle), or an agent with its own memory (a rule file), is refused at
configure: its policy node runs alone. `checkpoint:=` is still read, as a deprecated alias of `agent:=` (one warning
at start); both together is a start error.
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import time

import numpy as np

from cogol_ros.deploy.contract import Rejected, belief_names
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.managed import ManagedNode
from node_runtime.cdr import JointStateCodec
from node_runtime.messages import JointStateReader
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import MatchedPublisher, WaitLog, parse_wait_for
from policy_node import BeliefNodeConfig, agent_input, agent_kind, deprecation, load_policy
from policy_node.pairing import StampOrder
from policy_node.sim_check import check_episode_event

WAIT_FOR_DOC = ("Subscriber counts of belief to wait for before the first belief goes out, e.g. 'belief:2' (the "
                "policy node and a recorder); entries for action and action_cmd (the policy node's, in a composed "
                "agent) are skipped.")


class BeliefNode(ManagedNode):
    def __init__(self, **node_kwargs):
        super().__init__("belief_node", **node_kwargs)
        self.cfg = declare_config(self, BeliefNodeConfig, live={"agent": "at the next configure",
                                                                "backend": "at the next configure"},
                                  apply=self._apply, extra={"wait_for": ("", WAIT_FOR_DOC)})
        if deprecation(self.cfg):
            self.get_logger().warning(deprecation(self.cfg))
        self._want = parse_wait_for(self.get_parameter("wait_for").value, ("belief",), ("action", "action_cmd"))
        self._diag = Diagnostics(self, "belief")
        self._diag.values["lifecycle"] = "unconfigured"
        self.policy = None
        self._sub = self._pub = self._gate = self._events = None
        self._gate_wait = WaitLog(self.get_logger(), "advertising belief")
        self.on_belief = None
        """Called with (header, b_t, c_t) for each belief, before it is published: a policy node in this
        process (`policy_node.agent`) takes both without a DDS hop (c_t as this node read and checked it; the
        header a `node_runtime.cdr.Stamped`)."""
        self.autostart()

    def _apply(self, cfg: BeliefNodeConfig):
        self.cfg = cfg

    # -- lifecycle -------------------------------------------------------------------------------
    def _configure(self):
        path = self.cfg.agent
        if path and agent_kind(path) == "rule":
            raise ValueError(f"{path}: an agent with its own memory (a rule file or hindsight policy) has no belief; "
                             "run policy_node alone")
        self.policy, self.layout = load_policy(path, self.cfg.backend, needs=("encoder_step",))
        self._diag.values["backend"] = self.policy.backend
        self.input = agent_input(self.policy)
        if not self.input.has("belief"):
            raise ValueError(f"{path}: a {self.input.algo!r} policy has no belief; run policy_node alone")
        # the control loop's messages as bytes, packed and read without message objects (node_runtime.cdr)
        self._out = JointStateCodec(belief_names(self.policy.belief_dim))
        self._situation = JointStateReader(self.layout.situation_names)

    def _activate(self):
        self._order = StampOrder("situation")  # a fresh belief on the first situation after activation
        self._sub = self.create_subscription(msg_type("situation"), "situation", self._on_situation,
                                             subscriber_qos("situation"),
                                             event_callbacks=self._diag.lost_events("situation"), raw=True)
        self._events = self.create_subscription(msg_type("episode"), "episode", self._on_episode, qos("episode"))
        self._gate = self.create_timer(0.05, self._on_gate)

    def _deactivate(self):
        for destroy, entity in ((self.destroy_timer, self._gate), (self.destroy_subscription, self._sub),
                                (self.destroy_subscription, self._events)):
            if entity is not None:
                destroy(entity)
        if self._pub is not None:
            self._pub.destroy()
        self._sub = self._pub = self._gate = self._events = None

    def _cleanup(self):
        self.policy = None

    def _lifecycle_changed(self, label: str):
        self._diag.values["lifecycle"] = label

    def _on_gate(self):
        """Advertise the belief only once a situation publisher is matched: a policy node waits for this
        publisher and a sim for the policy, so the sim's first situation reaches this node in time."""
        if self._gate is None:  # a tick queued before the gate closed: advertise once only
            return
        if self._sub.get_publisher_count() == 0:
            return self._gate_wait.waiting(f"a publisher of {self._sub.topic_name}")
        self._open()

    def _open(self):
        if self._gate is not None:
            self.destroy_timer(self._gate)
            self._gate = None
            self._gate_wait.done()
        self._pub = MatchedPublisher(self, msg_type("belief"), "belief", qos("belief"), self._want.get("belief", 0))

    def _on_episode(self, msg):
        check_episode_event(self, msg.data, self.cfg.agent)

    # -- messages in -----------------------------------------------------------------------------
    def _on_situation(self, data: bytes):
        t0 = time.perf_counter()
        names, h, position, _, _ = self._situation.read(data)
        try:
            c = self.layout.situation_from(names, position)  # Rejected with its kind
            if self._order.admit(h.frame_id, h.stamp):
                self.policy.reset()
                self._diag.count("resets")
                self._diag.values["episode"] = h.frame_id
            b = self.policy.update_belief(c)[0]
        except Rejected as e:
            return self._diag.reject("situation", e)
        except ValueError as e:  # finite in float64, not in the encoder's float32: the belief is untouched
            return self._diag.reject("situation", Rejected("range", f"situation: {e}"))
        if not np.all(np.isfinite(b)):  # only a broken checkpoint gets here; its history is poisoned
            self.policy.reset()
            return self._diag.reject("situation", Rejected("nonfinite_belief",
                                                           f"situation of stamp {h.stamp} ns gave belief {b}"))
        self._diag.count("msgs_situation")
        if self.on_belief is not None:  # the action first: it is the loop's critical path
            self.on_belief(h, b, c)
        if self._pub is None:  # a situation came before the gate saw its publisher
            self._open()
        self._pub.publish(self._out.pack(h.stamp, h.frame_id, position=b))
        self._diag.count("msgs_belief")
        self._diag.latency.add(time.perf_counter() - t0)



def main(args=None):
    run_node("belief_node", BeliefNode, args, start_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    main()
