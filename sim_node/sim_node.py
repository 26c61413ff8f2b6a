"""The simulation node: publishes s_t and c_t of one CS-MDP, applies the action that answers them.

Lockstep (default): publish c_t and s_t with one stamp (the node clock; header.frame_id the episode tag
"ep<seed + k>.<run>"), wait for the action stamped with it (and, with an external feed, for the next feed
value), step, publish the reward of step t with the stamp of step t, then the env's step topics
(`EnvAdapter.step_topics`; inventory: the order placed per SKU on `action_cmd`, what a warehouse system
receives, and the day's per-SKU terms on `warehouse`). The
step runs inside the callback that brings the last missing input, so the loop adds no polling delay; a
one-shot timer applies the safe action (counted as the sim's) after `action_timeout`, and holds the last
feed value (a counted gap).
An action marked safe by the policy node (frame_id '<tag>|safe:<reason>') is applied and counted as the
policy's. Realtime: a timer at `rate` steps with the newest fresh action or the safe action; a tick that finds
no action for the step it closes (late, lost, or none) is counted as `missed_deadlines` (/diagnostics). The state
after an episode's last action is not published (nothing acts on it). With `episodes` > 0 the node exits
(code 0) after the last episode's end event has been acknowledged; with 0 it runs until shut down.

Start: the first step waits for an active policy (a `state` subscriber and an `action` publisher: the
policy node shows both only while active), for the `wait_for` subscriber counts, and for every subscriber
already on the graph of its topics (a recorder started before the sim) to be matched; `start_timeout` > 0
runs anyway after that many seconds (with safe actions), 0 waits for ever, saying what it waits for.

Parameters: the fields of `sim_node.loop.SimConfig` (descriptions, ranges, read-only flags: `ros2 param
describe`), `wait_for`; z, z_set (next episode), action_timeout, rate (next step), max_stamp_ahead and
start_timeout (at once) can be set while it runs; the rest are read-only.
    python -m sim_node.sim_node --ros-args -p z:=[1.5] -p seed:=7 -p episodes:=3 \
        -p env_kwargs:="'{\"episode_length\": 50}'"     # a JSON object, as a YAML string
All decisions (seeding, pairing, the feed queue) live in `sim_node.loop`.
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import dataclasses

import time
from collections import deque

from rclpy.node import Node
from rclpy.task import Future

from cogol_ros.deploy.contract import Rejected, episode_event, ns_to_stamp
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.flush import FLUSH_TIMEOUT, wait_all_acked
from node_runtime.cdr import JointStateCodec
from node_runtime.messages import JointStateReader, StampClock, header, stamp_ns
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import WaitLog, parse_wait_for
from sim_node.loop import SimConfig, SimLoop

LIVE = {"z": "at the next episode", "z_set": "at the next episode", "action_timeout": "from the next step",
        "rate": "from the next step", "max_stamp_ahead": "at once", "start_timeout": "at once"}
WAIT_FOR_DOC = ("Subscriber counts to wait for before the first step, e.g. 'state:2,situation:3,reward:1' "
                "(a recorder or a second consumer that must hear every step).")
MATCH_GRACE_S = 3.0
"""Seconds the start waits for a subscriber the graph shows but this node has not matched yet (a QoS
mismatch never matches: the sim then starts, with a warning naming the topic)."""


class SimNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("sim_node", **node_kwargs)
        self.cfg = declare_config(self, SimConfig, live=LIVE, apply=self._apply,
                                  extra={"wait_for": ("", WAIT_FOR_DOC)})
        self._diag = Diagnostics(self, "sim")
        try:
            self.loop = SimLoop(self.cfg, counts=self._diag.counters, run=f"{time.time_ns() // 1_000_000 % 36 ** 6:x}")
        except TypeError as e:  # the env's constructor refused a keyword
            raise ValueError(f"env_kwargs {dict(self.cfg.env_kwargs)} do not fit the {self.cfg.env} env: {e}") from None
        reported = ["steps", "episodes", "safe_actions", "safe_actions_sim", "safe_actions_policy", "timeouts"]
        reported += ["feed_gaps", "queue_drops", "lost_situation_in", "lost_situation_in_raw"] \
            if self.loop.external else []
        reported += ["missed_deadlines"] if self.loop.realtime else []
        self._diag.counters.update(dict.fromkeys(reported, 0))  # a monitor sees 0 from the start, not nothing
        self._answered: int | None = None
        """Stamp of the newest step whose action came (realtime: what a tick checks against the step it closes)."""
        # and the env's step topics (EnvAdapter.step_topics; inventory: the orders placed, the day's per-SKU terms)
        out = ("state", "situation", "reward", "episode") + self.loop.adapter.step_topic_names
        self._step_names = {t.topic: list(t.names(self.loop.spec)) for t in self.loop.adapter.step_topics
                            if t.names is not None}
        self._wait_for = parse_wait_for(self.get_parameter("wait_for").value, out)  # the topics this env's sim has
        self._msg = {t: msg_type(t) for t in out}
        self._pubs = {t: self.create_publisher(self._msg[t], t, qos(t)) for t in out}
        # the control loop's messages as serialized bytes, packed and read once without message objects (a
        # JointState built, converted and serialized per message cost more CPU than the sim's own step:
        # node_runtime.cdr, docs/benchmarks.md); the reward's codec follows the env's reward terms
        self._codec = {"state": JointStateCodec(self.loop.layout.joints),
                       "situation": JointStateCodec(self.loop.layout.situation_names), "reward": JointStateCodec(())}
        self._action = JointStateReader(self.loop.layout.action_joints)
        self._action_sub = self.create_subscription(msg_type("action"), "action", self._on_action,
                                                    subscriber_qos("action"),
                                                    event_callbacks=self._diag.lost_events("action"), raw=True)
        self._feed_subs = [self.create_subscription(msg_type(topic), topic, cb, subscriber_qos(topic),
                                                    event_callbacks=self._diag.lost_events(topic))
                           for topic, cb in (("situation_in", self._on_situation_in),
                                             ("situation_in_raw", self._on_situation_raw))] if self.loop.external else []
        self.finished = Future()
        self._phase = "start"
        self._stamps = StampClock(self.get_clock())
        self._step_times: deque[float] = deque(maxlen=100)
        self._t0 = time.monotonic()
        self._deadline_ns = 0
        self._deadline = self.create_timer(self.cfg.action_timeout, self._on_deadline, autostart=False)
        self._new_deadline_period = False
        self._ticker = self.create_timer(1.0 / self.cfg.step_rate, self._on_tick, autostart=False) \
            if self.loop.realtime else None
        self._ready_at: float | None = None
        self._start_wait = WaitLog(self.get_logger(), "first step")
        self._feed_wait = WaitLog(self.get_logger(), "episode begin")
        self._holding_since: int | None = None
        self._hold_logged = False
        """Step (of the run) from which the sim applies its own safe action because no action comes, or None."""
        self._starter = self.create_timer(0.02, self._on_start)

    def _apply(self, cfg: SimConfig):
        """A settable parameter changed (checked by SimConfig): z and z_set apply at the next episode's
        begin, action_timeout at the next step's deadline, rate at the next tick."""
        old, self.cfg = self.cfg, cfg
        self.loop.reconfigure(cfg)
        self._new_deadline_period |= cfg.action_timeout != old.action_timeout
        if self._ticker is not None and cfg.step_rate != old.step_rate:
            running = not self._ticker.is_canceled()
            self.destroy_timer(self._ticker)
            self._ticker = self.create_timer(1.0 / cfg.step_rate, self._on_tick, autostart=running)

    # -- start: wait for an active policy and every listener ------------------------------------
    def waiting_for(self) -> tuple[list[str], list[str]]:
        """(what the first step still needs, graph subscribers of the sim's topics not matched yet)."""
        need = []
        # by the resolved names (namespace and remaps applied): a policy remapped on one side only shows which
        lacking = []
        if self._pubs["state"].get_subscription_count() == 0:
            lacking.append(f"subscriber of {self._pubs['state'].topic_name}")
        if self._action_sub.get_publisher_count() == 0:
            lacking.append(f"publisher of {self._action_sub.topic_name}")
        if lacking:
            need.append(f"an active policy (no {' and no '.join(lacking)} yet)")
        for t, n in self._wait_for.items():
            have = self._pubs[t].get_subscription_count()
            if have < n:
                need.append(f"{n} subscribers of {self._pubs[t].topic_name} (wait_for; {have} so far)")
        unmatched = [f"{pub.topic_name} ({graph - pub.get_subscription_count()} on the graph not matched)"
                     for pub in self._pubs.values()
                     if (graph := self.count_subscribers(pub.topic_name)) > pub.get_subscription_count()]
        return need, unmatched

    def _on_start(self):
        need, unmatched = self.waiting_for()
        now = time.monotonic()
        timed_out = self.cfg.start_timeout > 0 and now - self._t0 >= self.cfg.start_timeout
        if need and not timed_out:
            return self._start_wait.waiting("; ".join(need))
        self._ready_at = self._ready_at or now
        if unmatched and now - self._ready_at < MATCH_GRACE_S:
            return
        self._starter.cancel()
        self._start_wait.done()
        if need:
            self.get_logger().warning(f"start_timeout ({self.cfg.start_timeout} s) passed without "
                                      f"{'; '.join(need)}: running with safe actions")
        if unmatched:
            self.get_logger().warning(f"starting although not matched after {MATCH_GRACE_S} s (QoS mismatch?): "
                                      f"{', '.join(unmatched)}")
        self._phase = "begin"
        if self._ticker is not None:
            self._ticker.reset()
        self._try_begin(forced=False)

    # -- the loop --------------------------------------------------------------------------------
    def _try_begin(self, forced: bool):
        if self.loop.can_begin() and (forced or self.loop.realtime or self.loop.feed_ready()):
            self._feed_wait.done()
            self._begin()
        else:
            self._feed_wait.waiting("the situation feed (a value on "
                                    + " or ".join(sub.topic_name for sub in self._feed_subs) + ")")
            if not self.loop.realtime:
                self._arm_deadline()

    def _arm_deadline(self):
        if self._new_deadline_period:  # action_timeout was set: the timer's period changes from this step
            self._new_deadline_period = False
            self.destroy_timer(self._deadline)
            self._deadline = self.create_timer(self.cfg.action_timeout, self._on_deadline, autostart=False)
        self._deadline_ns = self._now() + int(self.cfg.action_timeout * 1e9)
        self._deadline.reset()

    def _advance(self, forced: bool = False):
        """Lockstep: step as soon as the action (and the feed value) of the awaited step are in."""
        if self._phase == "begin":
            self._try_begin(forced)
        elif self._phase == "step":
            action = self.loop.gate.take(self._now())
            if not forced and (action is None or not self.loop.feed_ready()):
                return
            if action is None:
                self._diag.count("timeouts")
            self._step(action, self.loop.gate.taken_reason)

    def _on_deadline(self):
        if self._now() < self._deadline_ns:
            return  # made ready before the loop re-armed it (an executor that checks timers early)
        self._deadline.cancel()
        self._advance(forced=True)

    def _on_tick(self):
        if self._phase == "begin":
            self._try_begin(forced=False)
        elif self._phase == "step":
            action = self.loop.gate.take(self._now())
            if self._answered != self.loop.gate.awaited:  # this step's action is not in: an older one, or the safe one
                self._diag.count("missed_deadlines")
            self._step(action, self.loop.gate.taken_reason)

    def _begin(self):
        ep = self.loop.begin(self._stamps.next())
        self._diag.values["episode"] = ep.tag
        # what the episode ran in, so a bag alone says how to read it (cogol report: sizes, the action, prices)
        # and the names of its layout, so a belief or policy node of another env refuses at once (policy_node.sim_check)
        lay = self.loop.layout
        setup = {"env": self.cfg.env, "env_kwargs": dict(self.cfg.env_kwargs),
                 "names": {"state": list(lay.joints), "situation": list(lay.situation_names),
                           "action": list(lay.action_joints)}}
        if dataclasses.is_dataclass(getattr(self.loop.env, "config", None)):
            setup["config"] = dataclasses.asdict(self.loop.env.config)
        self._publish_event("begin", ep.tag, ep.stamp, z=ep.z, seed=ep.seed, **setup)
        self._open_step(ep.stamp)

    def _open_step(self, stamp: int):
        tag = self.loop.episode.tag
        self.loop.gate.open(stamp, tag)
        _, position, velocity = self.loop.layout.state_to_joint(self.loop.state)
        # the state first: a composed agent then holds s_t when its belief of c_t is done and acts at once,
        # before it publishes that belief (the situation first made the action wait for the belief's publish)
        self._pubs["state"].publish(self._codec["state"].pack(stamp, tag, position, velocity))
        self._pubs["situation"].publish(self._codec["situation"].pack(stamp, tag, self.loop.situation))
        self._phase = "step"
        if not self.loop.realtime:
            self._arm_deadline()

    def _step(self, action, safe_reason=None):
        self._deadline.cancel()
        stamp, tag = self.loop.gate.awaited, self.loop.episode.tag
        if (action is None) != (self._holding_since is not None):
            self._note_holding(action is None)
        elif action is None and not self._hold_logged:
            self._note_still_holding()
        result = self.loop.step(action, safe_reason)
        self._step_times.append(time.monotonic())
        if len(self._step_times) > 1:
            self._diag.values["step_rate_hz"] = (len(self._step_times) - 1) / max(
                self._step_times[-1] - self._step_times[0], 1e-9)
        if not result.done:
            self._open_step(self._stamps.next())  # the next state first: it is on the loop's critical path
        names = ("reward", *result.terms)
        if self._codec["reward"].names != names:  # the env's reward terms: the same every step, made once
            self._codec["reward"] = JointStateCodec(names)
        self._pubs["reward"].publish(self._codec["reward"].pack(stamp, tag, [result.reward, *result.terms.values()]))
        for topic, values in result.topics.items():  # the env's step topics: a named vector, or values only
            names = self._step_names.get(topic)
            self._pubs[topic].publish(self._msg[topic](data=values.tolist()) if names is None else
                                      self._msg[topic](header=header(stamp, tag), name=names, position=values.tolist()))
        if result.done:
            ep = self.loop.end()
            self._publish_event("end", tag, stamp, steps=ep.steps, safe_actions=ep.safe_actions,
                                safe_actions_by=dict(ep.safe_by), **{"return": ep.ret})
            if self.loop.finished:
                self._finish()
            else:
                self._phase = "begin"
                self._try_begin(forced=False)

    def _note_holding(self, holding: bool):
        """Log when the sim holds its own safe action (no valid action in time: the policy is gone, deactivated or
        too slow), from the second step in a row (one late answer is a counted timeout, not a hold), and when
        actions come again after such a hold."""
        steps = self._diag.counters.get("steps", 0)
        if holding:
            self._holding_since = steps
            self._hold_logged = False
        else:
            if self._hold_logged:
                self.get_logger().info(f"actions from the policy again after {steps - self._holding_since} "
                                       "safe actions")
            self._holding_since = None

    def _note_still_holding(self):
        steps = self._diag.counters.get("steps", 0)
        self._hold_logged = True
        self.get_logger().warning(
            f"no valid action for steps {self._holding_since + 1} and {steps + 1} within {self.cfg.action_timeout:g} s"
            + ("" if self.loop.realtime else " (action_timeout)")
            + ": applying the safe action until the policy answers again")

    def _finish(self):
        self._phase = "done"
        self._deadline.cancel()
        if self._ticker is not None:
            self._ticker.cancel()
        self.get_logger().info(f"ran {self.cfg.episodes} episodes")
        self.finished.set_result(True)

    def flush(self, timeout: float = FLUSH_TIMEOUT):
        """Wait until subscribers have the last rewards and events, then publish the final diagnostics and wait
        for them too (node_runtime.flush: up to `timeout` s in all, at once when everything is acknowledged)."""
        t0 = time.monotonic()
        late = wait_all_acked({t: self._pubs[t] for t in ("reward", "episode", *self.loop.adapter.step_topic_names)},
                              timeout)
        if late:
            self.get_logger().warning(f"exiting with unacknowledged messages on {', '.join(late)} after {timeout:g} s: "
                                      "a subscriber may miss the last of them")
        self._diag.publish()
        self._diag.wait_for_all_acked(max(0.5, timeout - (time.monotonic() - t0)))

    # -- messages in -----------------------------------------------------------------------------
    def _on_action(self, data: bytes):
        now = self._now()
        names, h, _, _, effort = self._action.read(data)
        try:
            a = self.loop.read_action(names, effort)
            self.loop.gate.offer(h.stamp, h.frame_id, a, now)
        except Rejected as e:
            return self._diag.reject("action", e)
        self._diag.count("msgs_action")
        stamp = h.stamp
        self._answered = stamp
        self._diag.latency.add((now - stamp) * 1e-9)
        if not self.loop.realtime:
            self._advance()

    def _on_situation_in(self, msg):
        self._on_feed("situation_in", lambda: self.loop.push_situation(msg.name, msg.position, stamp_ns(msg.header),
                                                                       self._now()))

    def _on_situation_raw(self, msg):
        self._on_feed("situation_in_raw", lambda: self.loop.push_situation_raw(msg.data))

    def _on_feed(self, topic, push):
        try:
            push()
        except Rejected as e:
            return self._diag.reject(topic, e)
        self._diag.count(f"msgs_{topic}")
        if not self.loop.realtime:
            self._advance()

    # -- helpers ---------------------------------------------------------------------------------
    def _now(self) -> int:
        return self._stamps.now()

    def _publish_event(self, event: str, tag: str, stamp: int, **fields):
        data = episode_event(event, tag, ns_to_stamp(stamp), **fields)
        self._pubs["episode"].publish(self._msg["episode"](data=data))


def main(args=None):
    # with episodes > 0 the node ends after them, once the last messages are acknowledged (flush)
    run_node("sim_node", SimNode, args, start_errors=(ValueError, KeyError),
             finished=lambda node: node.finished if node.cfg.episodes else None, on_finished=lambda node: node.flush())


if __name__ == "__main__":
    main()
