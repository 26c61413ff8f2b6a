"""Record topics into a rosbag2 bag: the raw CDR bytes written straight through, closed whole on SIGINT/SIGTERM.

    python -m sim_node.recorder --ros-args -p topics:="[state, situation, action, belief, reward, episode]" \\
        -p bag:=/path/out [-p types:="[my_topic=std_msgs/msg/Float64MultiArray]"] [-p depth:=1000]

* Types: contract topics (msgs_doc/contract.yaml, matched by name or last name segment, so a namespaced
  or remapped `robot1/state` is still `state`) take the contract's type; `types` entries `topic=pkg/msg/Name`
  add or override others (the type must be in the ROS 2 Jazzy typestore of rosbags).
* QoS: the contract's reliability and durability (transient_local on `episode` picks up the events a late
  recorder missed), keep-last `depth` so a burst waits for the callback instead of being overwritten; topics
  outside the contract: reliable, volatile. The bag records each topic's offered QoS (its publishers' profiles
  when its first message arrives, as `ros2 bag record` does), under its fully qualified name.
* Log time: the wall-clock receive time in nanoseconds (what `ros2 bag record` stores), never earlier than the
  previous message's (a bag closed by a write error has no index, and readers then need log times in order);
  the step stamp stays in each message's header, which is what `cogol_ros.deploy.bag.read_situations` reads.
* Signals: the main idiom of every node (`node_runtime.process.run_node`). SIGINT and SIGTERM only set a
  flag that the spin loop checks every 0.1 s, so a signal never lands inside a write (a KeyboardInterrupt
  there could leave the MCAP index pointing at a record that was never written); the recorder then takes what DDS
  already delivered (until no message came for 0.25 s, at most 2 s: `node_runtime.process.drain`, so the last
  episode event a launcher heard before forwarding the stop is in the bag too); destroying the node closes
  the writer (summary, metadata.yaml). A close that hangs is ended by the stop watchdog, with a non-zero code.
* Start order: `after:="[belief, action]"` subscribes those topics first and the others only once each of
  them has a matched publisher. A sim waits for the recorder's subscriptions to its own topics before its
  first step (`wait_for`, or any subscriber on the graph), and the belief and policy nodes hold their first
  message until their subscribers are matched (their `wait_for`), so with `after` naming the agent's outputs
  the recorder hears the first belief and action too, whichever process started first (what `cogol up` does).
* Losses: every subscription counts messages DDS reports lost (message-lost event) as `lost_<topic>`.
* Write errors (a full disk): as rosbag2 does, one ERROR line; the bag is closed at once with everything that
  reached the disk (`cogol_ros.deploy.bag.BagWriter`: at most one chunk, `CHUNK_BYTES`, was still in memory,
  and it is written too if the space the bag reserved for closing holds it), so it reads with rosbags and
  `ros2 bag`. The recorder keeps running (recording is no part of the control loop: the stack goes on) and
  counts every later message as `dropped_<topic>`; its status is ERROR, and at the stop it logs the messages
  kept and dropped and exits with code 1 (`node_runtime.process.EXIT_FAILED`), which `cogol up` reports.
  The chunk in progress goes to disk every second (`flush`), so a crash loses at most that much.
* Start errors (an existing bag path, a topic without a type) are a fatal log line and exit code 2.
* Executor: rclpy's EventsExecutor with one-argument callbacks: measured here about 40k raw JointState
  msgs/s against 4.6k for SingleThreadedExecutor; the recorder runs no torch, so its caveats do not apply.
* Diagnostics on /diagnostics: messages received per topic (`msgs_<topic>`, slashes as "_", and their mean rates
  `msgs_<topic>_rate_hz`; after a write error those not in the bag are `dropped_<topic>` as well), the write time
  per message p50/p99 (`latency_p50_ms`, `latency_p99_ms`).
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import importlib
import os
import time
from dataclasses import dataclass
from datetime import datetime

from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from cogol_ros.deploy.bag import BagWriteError, BagWriter, qos_profile, typestore
from cogol_ros.deploy.contract import load_contract
from msgs_doc.ros import qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.params import declare_config
from node_runtime.process import EXIT_FAILED, run_node

FLUSH_PERIOD_S = 1.0
"""Seconds between two flushes of the bag (what a crash of the recorder can lose)."""

DEFAULT_TOPICS = ["state", "situation", "action", "belief", "reward", "episode"]


def parse_types(entries: list[str]) -> dict[str, str]:
    """`topic=pkg/msg/Name` entries as {topic: type}; ValueError naming a malformed entry."""
    out = {}
    for entry in entries:
        topic, sep, msgtype = entry.partition("=")
        if not sep or not topic.strip() or msgtype.strip().count("/") != 2:
            raise ValueError(f"types entry {entry!r} must be topic=pkg/msg/Name")
        out[topic.strip()] = msgtype.strip()
    return out


def message_class(msgtype: str):
    pkg, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise ValueError(f"message type {msgtype} is not installed for rclpy") from None


def subscription_plan(topics: list[str], types: dict[str, str], depth: int) -> dict[str, tuple[str, QoSProfile]]:
    """{topic: (type, subscription QoS)}: contract topics (by name or last name segment) take the contract's
    type, reliability and durability; `types` overrides or adds types; the history is keep-last `depth`
    (at least the contract's). ValueError for a topic without a type or a type rosbags cannot store."""
    if not topics or depth < 1:
        raise ValueError(f"need at least one topic and depth >= 1, got topics={topics}, depth={depth}")
    contract = load_contract()["topics"]
    plan = {}
    for t in topics:
        key = t if t in contract else t.rstrip("/").rsplit("/", 1)[-1]
        msgtype = types.get(t) or (contract[key]["type"] if key in contract else None)
        if msgtype is None:
            raise ValueError(f"topic {t!r} is not in the contract; give its type with types:=[{t}=pkg/msg/Name]")
        if msgtype not in typestore().types:
            raise ValueError(f"type {msgtype} of {t} is unknown to the rosbags ROS 2 Jazzy typestore")
        base = qos(key) if key in contract else QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                                                            durability=DurabilityPolicy.VOLATILE)
        plan[t] = (msgtype, QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(depth, base.depth),
                                       reliability=base.reliability, durability=base.durability))
    return plan


def offered_qos(infos) -> list:
    """The publishers' QoS profiles (rclpy TopicEndpointInfo) as rosbag2 metadata stores them."""
    return [qos_profile(q.reliability.name.lower(), q.durability.name.lower(), q.depth, q.history.name.lower(),
                        q.deadline.nanoseconds, q.lifespan.nanoseconds, q.liveliness.name.lower(),
                        q.liveliness_lease_duration.nanoseconds, q.avoid_ros_namespace_conventions)
            for q in (i.qos_profile for i in infos)]


@dataclass(frozen=True)
class RecorderConfig:
    """The recorder's parameters (all read-only: the bag and its subscriptions are set up at start)."""

    topics: tuple[str, ...] = tuple(DEFAULT_TOPICS)
    """Topics to record (contract topics by name or last name segment, others with a type in `types`)."""
    types: tuple[str, ...] = ()
    """topic=pkg/msg/Name entries: the type of a topic outside the contract (or one to override)."""
    bag: str = ""
    """The bag folder to write (must not exist); empty: rosbag2_<date>-<time> in the working directory."""
    depth: int = 1000
    """Keep-last depth of each subscription: a burst waits for the writer instead of being overwritten."""
    after: tuple[str, ...] = ()
    """Topics whose publishers must be matched before the other topics are subscribed (the agent's outputs)."""

    RANGES = {"depth": (1, 10**7)}

    @classmethod
    def from_params(cls, p: dict) -> "RecorderConfig":
        p = dict(p)
        for name in ("topics", "types", "after"):
            p[name] = tuple(p.get(name) or ())
        if isinstance(p.get("depth"), bool) or not isinstance(p.get("depth"), int):
            raise ValueError(f"depth must be an integer, got {p.get('depth')!r}")
        return cls(**p)


class Recorder(Node):
    """Subscribes raw to the chosen topics and appends every message to one bag."""

    def __init__(self):
        super().__init__("recorder")
        cfg = declare_config(self, RecorderConfig)
        topics, after, depth = list(cfg.topics), list(cfg.after), cfg.depth
        extra = parse_types(list(cfg.types))
        bag = cfg.bag or datetime.now().strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        plan = subscription_plan(topics, extra, depth)
        if set(after) - set(plan):
            raise ValueError(f"after: {sorted(set(after) - set(plan))} are not among the recorded topics {topics}")
        self._bag = BagWriter(bag)  # refuses an existing path (or a disk without room to close) before subscribing
        try:
            self._diag = Diagnostics(self, "recorder")
            self._diag.values["bag"] = str(self._bag.path)
            self._last_log_time = 0
            self._drop_keys: dict[str, str] = {}
            self._flusher = self.create_timer(FLUSH_PERIOD_S, self._on_flush)
            self._types, self._conns, self._names, self._keys = {}, {}, {}, {}
            self._plan, self._first = plan, {}
            for t in after:
                self._first[t] = self._subscribe(t)
            self._gate = None
            if self._first:
                self._gate = self.create_timer(0.02, self._on_gate)
            else:
                self._subscribe_rest()
        except BaseException:  # a stop (or an error) while starting: no empty bag is left behind
            self._bag.discard()
            raise

    def _subscribe(self, t: str):
        msgtype, profile = self._plan[t]
        sub = self.create_subscription(message_class(msgtype), t, lambda data, t=t: self._on_message(t, data),
                                       profile, raw=True, event_callbacks=self._diag.lost_events(t))
        self._types[t], self._names[t] = msgtype, sub.topic_name
        self._keys[t] = "msgs_" + t.strip("/").replace("/", "_")
        return sub

    def _on_gate(self):
        if all(sub.get_publisher_count() > 0 for sub in self._first.values()):
            self.destroy_timer(self._gate)
            self._subscribe_rest()

    def _subscribe_rest(self):
        for t in self._plan:
            if t not in self._first:
                self._subscribe(t)
        self.get_logger().info(f"recording {', '.join(self._names.values())} to {self._bag.path}")

    def _on_message(self, topic: str, data: bytes) -> None:
        received = self._last_log_time = max(time.time_ns(), self._last_log_time)
        conn = self._conns.get(topic) or self._connect(topic)
        t0 = time.perf_counter()
        self._diag.count(self._keys[topic])  # every message received; those not in the bag are dropped_<topic> too
        try:
            written = self._bag.write_connection(conn, received, data)
        except BagWriteError as e:
            return self._on_write_error(e)
        if not written:  # the bag was closed by a write error
            key = self._drop_keys.get(topic) or self._drop_keys.setdefault(topic, "dropped_" + self._keys[topic][5:])
            return self._diag.count(key)
        self._diag.latency.add(time.perf_counter() - t0)

    def _on_flush(self):
        try:
            self._bag.flush()
        except BagWriteError as e:
            self._on_write_error(e)

    def _on_write_error(self, e: BagWriteError) -> None:
        """The bag closed itself with what reached the disk: say so once; later messages count as dropped."""
        self.destroy_timer(self._flusher)
        self._diag.error = f"bag write failed ({os.strerror(e.errno)})" if e.errno else "bag write failed"
        self._diag.values["msgs_kept"] = self._bag.messages_kept
        for t, name in self._names.items():
            if self._bag.dropped.get(name):
                self._diag.count("dropped_" + self._keys[t][5:], self._bag.dropped[name])
        self.get_logger().error(f"{e.strerror}; recording stopped (messages from now on are counted as dropped, the "
                                "control loop goes on)")

    @property
    def received(self) -> int:
        """Messages received so far, on all topics (what a stop's drain watches)."""
        return sum(self._diag.counters.get(k, 0) for k in self._keys.values())

    @property
    def exit_code(self) -> int:
        """0, or EXIT_FAILED when the bag lost messages to a write error."""
        return EXIT_FAILED if self._bag.error is not None else 0

    def _connect(self, topic: str):
        name = self._names[topic]
        conn = self._conns[topic] = self._bag.add_topic(name, self._types[topic],
                                                        offered_qos(self.get_publishers_info_by_topic(name)))
        return conn

    def close(self) -> None:
        """Close the bag (topics that never had a message are listed with a count of 0); after a write error
        (the bag closed itself then) log what it kept and what was dropped."""
        if self._bag.error is not None:
            kept = ", ".join(f"{n}: {c}" for n, c in self._bag.kept.items())
            dropped = sum(v for k, v in self._diag.counters.items() if k.startswith("dropped_"))
            self.get_logger().error(f"bag {self._bag.path} is incomplete after a write error "
                                    f"({self._bag.error.strerror}): kept {self._bag.messages_kept} messages ({kept}), "
                                    f"dropped {dropped}")
            self._diag.publish()
            self._diag.wait_for_all_acked(2.0)  # so that a launcher watching /diagnostics has the final counts
            return
        if self._bag.closed:
            return
        for topic in self._plan:
            if topic not in self._names:
                self._names[topic] = self.resolve_topic_name(topic)
                self._types[topic] = self._plan[topic][0]
            if topic not in self._conns:
                self._connect(topic)
        try:
            self._bag.close()
        except BagWriteError as e:
            self._on_write_error(e)
            return self.close()
        counts = ", ".join(f"{self._names[t]}: {self._bag.count(self._names[t])}" for t in self._names)
        self.get_logger().info(f"closed {self._bag.path} ({counts})")

    def destroy_node(self) -> None:
        """Close the bag whole, then leave the graph: however the node ends, its bag is readable."""
        self.close()
        super().destroy_node()


def main(args=None):
    run_node("recorder", Recorder, args, start_errors=(ValueError, OSError), executor=EventsExecutor,
             exit_code=lambda node: node.exit_code, progress=lambda node: node.received)


if __name__ == "__main__":
    main()
