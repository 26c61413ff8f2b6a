"""The situation feed node: drives a sim with situation_source:=external from a process, a file or a bag.

`pace:=rate` publishes one value per 1/rate seconds (a live sensor). `pace:=state` publishes on demand,
which keeps a lockstep sim and the feed in step exactly: c_1 at start, the next value each time a
`state` arrives (so c_{t+1} is on its way while the policy answers s_t) and, after each episode's end
event, c_1 again (`restart`: a process draws a new c_1, a replay starts over from its first value).
The feed waits for the sim to subscribe (for ever, or `start_timeout` s) and exits when a non-looping
replay runs out. Its parameters are the fields of `FeedConfig` (all read-only: a stream is set up at
start). What it publishes (configuration, replay, process) is decided in `sim_node.feed`, without ROS.

    python -m sim_node.situation_feed --ros-args -p source:=process -p z:=[3.0] -p pace:=state
    python -m sim_node.situation_feed --ros-args -p source:=file -p file:=demand.csv -p form:=raw -p rate:=1.0
    python -m sim_node.situation_feed --ros-args -p source:=bag -p bag:=run1 -p topic:=situation -p loop:=true
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import time

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.task import Future

from cogol_ros.deploy.contract import ContractError, parse_episode_event
from cogol_ros.envs import get_spec
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.flush import FLUSH_TIMEOUT, wait_all_acked
from node_runtime.messages import StampClock, header
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import WaitLog
from sim_node.feed import FeedConfig, make_stream


class SituationFeed(Node):
    def __init__(self, **node_kwargs):
        super().__init__("situation_feed", **node_kwargs)
        self.cfg = declare_config(self, FeedConfig)
        self.stream = make_stream(self.cfg)
        self._names = list(get_spec(self.cfg.env, **self.cfg.env_kwargs).situation_names)
        self._topic = "situation_in" if self.cfg.form == "stamped" else "situation_in_raw"
        self._pub = self.create_publisher(msg_type(self._topic), self._topic, qos(self._topic))
        self._diag = Diagnostics(self, "situation_feed")
        self._stamps = StampClock(self.get_clock())
        self.finished = Future()
        self._state_sub = None
        if self.cfg.pace == "state":
            self._state_sub = self.create_subscription(msg_type("state"), "state", self._on_state,
                                                     subscriber_qos("state"))
            events = qos("episode")
            events.durability = DurabilityPolicy.VOLATILE  # only ends that happen from now on restart the feed
            self.create_subscription(msg_type("episode"), "episode", self._on_episode, events)
        rate = self.cfg.rate or 1.0 / get_spec(self.cfg.env, **self.cfg.env_kwargs).dt
        self._ticker = self.create_timer(1.0 / rate, self._publish_next, autostart=False)
        self._t0 = time.monotonic()
        self._wait = WaitLog(self.get_logger(), "publishing situations")
        self._starter = self.create_timer(0.02, self._on_start)

    def _on_start(self):
        ready = self._pub.get_subscription_count() > 0 and (
            self._state_sub is None or self._state_sub.get_publisher_count() > 0)
        waited = time.monotonic() - self._t0
        if not ready and (self.cfg.start_timeout == 0 or waited < self.cfg.start_timeout):
            return self._wait.waiting("the sim to subscribe to " + self._pub.topic_name)
        self._starter.cancel()
        self._wait.done()
        if self.cfg.pace == "rate":
            self._ticker.reset()
        self._publish_next()

    def _on_state(self, msg):
        if self._starter.is_canceled():
            self._publish_next()

    def _on_episode(self, msg):
        try:
            ev = parse_episode_event(msg.data)
        except ContractError as e:
            return self._diag.problem("rejected_episode", f"rejected episode event: {e}")
        if ev["event"] == "end" and self._starter.is_canceled():
            self.stream.restart()
            self._publish_next()

    def _publish_next(self):
        if self.finished.done():
            return
        c = self.stream.next()
        if c is None:
            self._ticker.cancel()
            self.get_logger().info("replay finished")
            self.finished.set_result(True)
            return
        if self.cfg.form == "raw":
            msg = msg_type(self._topic)(data=c.tolist())
        else:
            msg = msg_type(self._topic)(header=header(self._stamps.next()), name=self._names, position=c.tolist())
        self._pub.publish(msg)
        self._diag.count("msgs_published")

    def flush(self, timeout: float = FLUSH_TIMEOUT):
        """Wait until the sim has the last values (node_runtime.flush), then publish the final diagnostics."""
        if wait_all_acked({self._topic: self._pub}, timeout):
            self.get_logger().warning(f"exiting with unacknowledged values on {self._topic} after {timeout:g} s: "
                                      "the sim may miss the last of them")
        self._diag.publish()


def main(args=None):
    run_node("situation_feed", SituationFeed, args, start_errors=(ValueError, KeyError, OSError, ImportError, TypeError),
             finished=lambda node: node.finished, on_finished=lambda node: node.flush())


if __name__ == "__main__":
    main()
