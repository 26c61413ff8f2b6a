"""The belief node: the context encoder run on the situation stream, one GRU step per message.

Each accepted `situation` c_t yields `belief` b_t = q(z | c_1:t) (names b.mean*, b.var*, position =
values) with the situation's header (stamp and episode tag), so the policy node pairs it with s_t and
c_t exactly. The belief forgets its history when the episode tag (header.frame_id) changes. Bad
messages (NaN, wrong names or length, empty, a repeated or older stamp within an episode) are
rejected before they touch the belief: counted, logged at a limited rate, the node keeps running.

    python -m policy_node.belief_node --ros-args -p checkpoint:=/path/policy.safetensors

A checkpoint without a belief (situational, oracle) is refused at start: its policy node runs alone.
The belief is advertised once a situation publisher is matched (see `_on_gate`).
"""
from __future__ import annotations

import time

import numpy as np
import torch
from rclpy.node import Node

from cogol_ros.contract import ContractError, Rejected, belief_names, rejection_kind
from msgs_doc.ros import msg_type, qos
from node_runtime.diagnostics import LOG_THROTTLE_S, Diagnostics
from node_runtime.messages import doubles, stamp_ns
from node_runtime.process import run_node
from policy_node import agent_input, load_policy
from policy_node.pairing import StampOrder


class BeliefNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("belief_node", **node_kwargs)
        path = self.declare_parameter("checkpoint", "").value
        self.policy, self.layout = load_policy(path)
        self.input = agent_input(self.policy)
        if not self.input.has("belief"):
            raise ValueError(f"{path}: a {self.input.algo!r} policy has no belief; run policy_node alone")
        self._situation_names = list(self.layout.situation_names)
        self._order = StampOrder("situation")
        self._diag = Diagnostics(self, "belief")
        self._out = msg_type("belief")(name=belief_names(self.policy.belief_dim))  # reused: publish copies it
        self._sub = self.create_subscription(msg_type("situation"), "situation", self._on_situation, qos("situation"))
        self._pub = None
        self._gate = self.create_timer(0.05, self._on_gate)

    def _on_gate(self):
        """Advertise the belief only once a situation publisher is matched: a policy node waits for this
        publisher and a sim for the policy, so the sim's first situation reaches this node in time."""
        if self._sub.get_publisher_count() == 0:
            return self.get_logger().warning("waiting for a situation publisher before advertising the belief",
                                             throttle_duration_sec=LOG_THROTTLE_S)
        self._open()

    def _open(self):
        self.destroy_timer(self._gate)
        self._pub = self.create_publisher(msg_type("belief"), "belief", qos("belief"))

    def _on_situation(self, msg):
        t0 = time.perf_counter()
        h = msg.header
        try:
            c = self._read(msg.name, msg.position)
            if self._order.admit(h.frame_id, stamp_ns(h)):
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
                                                           f"situation of stamp {stamp_ns(h)} ns gave belief {b}"))
        self._diag.count("msgs_situation")
        if self._pub is None:  # a situation came before the gate saw its publisher
            self._open()
        out = self._out
        out.header = h
        out.position = doubles(b)
        self._pub.publish(out)
        self._diag.count("msgs_belief")
        self._diag.latency.add(time.perf_counter() - t0)

    def _read(self, names, values) -> np.ndarray:
        try:
            return self.layout.situation_from(names, values)
        except ContractError as e:
            kind = rejection_kind(values, len(self._situation_names), names, self._situation_names)
            raise Rejected(kind, str(e)) from e


def main(args=None):
    torch.set_num_threads(1)  # one small network per message: more threads only contend with the other nodes
    run_node("belief_node", BeliefNode, args)


if __name__ == "__main__":
    main()
