"""The situation feed node: drives a sim with situation_source:=external from a process, a file or a bag.

`pace:=rate` publishes one value per 1/rate seconds (a live sensor). `pace:=state` publishes on demand,
which keeps a lockstep sim and the feed in step exactly: c_1 at start, the next value each time a
`state` arrives (so c_{t+1} is on its way while the policy answers s_t) and, after each episode's end
event, c_1 again (`restart`: a process draws a new c_1, a replay starts over from its first value).
The feed waits for the sim to subscribe (at most `start_delay` s) and exits when a non-looping replay
runs out.

    python -m sim_node.situation_feed --ros-args -p source:=process -p z:=[3.0] -p pace:=state
    python -m sim_node.situation_feed --ros-args -p source:=file -p file:=demand.csv -p form:=raw -p rate:=1.0
    python -m sim_node.situation_feed --ros-args -p source:=bag -p bag:=run1 -p topic:=situation -p loop:=true
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Header

from cogol_ros.contract import ContractError, parse_episode_event
from cogol_ros.envs import get_spec, situation_process
from msgs_doc.ros import Diagnostics, RateLimitedLog, msg_type, qos, run_node
from sim_node.loop import SituationStream, episode_z_index, parse_json_object

PARAMS = {"source": "process", "env": "tracking", "z": [], "z_set": "test", "seed": 0, "file": "", "sequence": 0,
          "bag": "", "topic": "situation", "complete_only": False, "rate": 0.0, "form": "stamped", "loop": False,
          "pace": "rate", "start_delay": 5.0, "env_kwargs": ""}


@dataclass(frozen=True)
class FeedConfig:
    """What the feed publishes and when; the node's parameters of the same names."""

    source: str = "process"
    """"process" (the env's situation process), "file" (.npz/.csv via cogol_ros.data) or "bag"."""
    env: str = "tracking"
    z: tuple[float, ...] = ()
    """z of the process; empty: row `episode_z_index(M, seed)` of `z_set`."""
    z_set: str = "test"
    seed: int = 0
    """Seed of the process's generator."""
    file: str = ""
    sequence: int = 0
    """Which sequence of the file or bag to replay."""
    bag: str = ""
    topic: str = "situation"
    """Topic of the bag whose situations are replayed (one sequence per recorded episode)."""
    complete_only: bool = False
    """Replay only episodes the bag holds whole (a recording started or stopped mid-episode)."""
    rate: float = 0.0
    """Values per second with pace "rate"; 0 means 1/dt of the env."""
    form: str = "stamped"
    """"stamped" (situation_in, JointState) or "raw" (situation_in_raw, Float64MultiArray)."""
    loop: bool = False
    """Replay again from c_1 when the sequence ends (otherwise the feed exits)."""
    pace: str = "rate"
    """"rate" (a timer) or "state" (on demand: one value per sim state, a fresh sequence per episode)."""
    start_delay: float = 5.0
    """Seconds to wait for the sim to subscribe before publishing anyway."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        for name, allowed in (("source", ("process", "file", "bag")), ("form", ("stamped", "raw")),
                              ("pace", ("rate", "state"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.source == "file" and not self.file:
            raise ValueError("source:=file needs file:=<path.npz|path.csv>")
        if self.source == "bag" and not self.bag:
            raise ValueError("source:=bag needs bag:=<rosbag2 folder>")
        if self.seed < 0 or self.sequence < 0 or not np.isfinite(self.rate) or self.rate < 0 or self.start_delay < 0:
            raise ValueError("seed and sequence must be >= 0, rate and start_delay finite and >= 0")
        object.__setattr__(self, "z", tuple(float(v) for v in self.z))

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> FeedConfig:
        p = dict(params)
        p["env_kwargs"] = parse_json_object(p.get("env_kwargs"), "env_kwargs")
        z = p.get("z")
        p["z"] = () if z is None else tuple(z) if isinstance(z, (list, tuple)) else (z,)
        for name in ("rate", "start_delay"):
            if name in p:
                p[name] = float(p[name])
        return cls(**p)


def replay_sequence(data: Any, names: tuple[str, ...], index: int) -> np.ndarray:
    """Sequence `index` of SituationData (or an (M, T, dc) / (T, dc) array) in the env's channel order."""
    if hasattr(data, "sequences"):
        found = tuple(data.channel_names)
        if set(found) != set(names):
            raise ValueError(f"replay channels {found} do not match the env's {names}")
        seqs = data.sequences[:, :, [found.index(n) for n in names]]
    else:
        seqs = np.asarray(data, dtype=np.float64)
        seqs = seqs[None] if seqs.ndim == 2 else seqs
    if not 0 <= index < len(seqs):
        raise ValueError(f"sequence {index} out of range: the replay has {len(seqs)} sequences")
    return seqs[index]


def make_stream(cfg: FeedConfig) -> SituationStream:
    spec = get_spec(cfg.env, **cfg.env_kwargs)
    if cfg.source == "process":
        pool = np.asarray([cfg.z]) if cfg.z else spec.z_set(cfg.z_set)
        z = pool[0 if cfg.z else episode_z_index(len(pool), cfg.seed)]
        return SituationStream(process=situation_process(cfg.env, **cfg.env_kwargs), z=z,
                               rng=np.random.default_rng(cfg.seed))
    if cfg.source == "file":
        from cogol_ros.data import load

        data = load(cfg.file, expected_channels=spec.situation_names)
    else:
        from cogol_ros.bag import read_situations

        data = read_situations(cfg.bag, cfg.topic, env=cfg.env, env_kwargs=cfg.env_kwargs,
                               complete_only=cfg.complete_only)
    return SituationStream(values=replay_sequence(data, spec.situation_names, cfg.sequence), loop=cfg.loop)


class SituationFeed(Node):
    def __init__(self, **node_kwargs):
        super().__init__("situation_feed", **node_kwargs)
        dynamic = ParameterDescriptor(dynamic_typing=True)
        self.cfg = FeedConfig.from_params({k: self.declare_parameter(k, v, dynamic).value for k, v in PARAMS.items()})
        self.stream = make_stream(self.cfg)
        self._names = list(get_spec(self.cfg.env, **self.cfg.env_kwargs).situation_names)
        self._topic = "situation_in" if self.cfg.form == "stamped" else "situation_in_raw"
        self._pub = self.create_publisher(msg_type(self._topic), self._topic, qos(self._topic))
        self._diag = Diagnostics(self, "situation_feed")
        self._log = RateLimitedLog(self.get_logger())
        self._stamp = 0
        self.finished = Future()
        self._state_sub = None
        if self.cfg.pace == "state":
            self._state_sub = self.create_subscription(msg_type("state"), "state", self._on_state, qos("state"))
            events = qos("episode")
            events.durability = DurabilityPolicy.VOLATILE  # only ends that happen from now on restart the feed
            self.create_subscription(msg_type("episode"), "episode", self._on_episode, events)
        rate = self.cfg.rate or 1.0 / get_spec(self.cfg.env, **self.cfg.env_kwargs).dt
        self._ticker = self.create_timer(1.0 / rate, self._publish_next, autostart=False)
        self._t0 = time.monotonic()
        self._starter = self.create_timer(0.02, self._on_start)

    def _on_start(self):
        ready = self._pub.get_subscription_count() > 0 and (
            self._state_sub is None or self._state_sub.get_publisher_count() > 0)
        if not ready and time.monotonic() - self._t0 < self.cfg.start_delay:
            return
        self._starter.cancel()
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
            self._diag.count("rejected_episode")
            return self._log.warn("episode", f"rejected episode event: {e}")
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
            self._stamp = max(self.get_clock().now().nanoseconds, self._stamp + 1)
            h = Header(stamp=Time(sec=self._stamp // 1_000_000_000, nanosec=self._stamp % 1_000_000_000))
            msg = msg_type(self._topic)(header=h, name=self._names, position=c.tolist())
        self._pub.publish(msg)
        self._diag.count("msgs_published")

    def flush(self, timeout: float = 3.5):
        """Wait until the sim has the last values (acknowledged on the writer's heartbeat, 3 s by default)."""
        self._pub.wait_for_all_acked(Duration(seconds=timeout))
        self._diag.publish()


def main(args=None):
    run_node("situation_feed", SituationFeed, args, start_errors=(ValueError, KeyError, OSError, ImportError),
             finished=lambda node: node.finished, on_finished=lambda node: node.flush())


if __name__ == "__main__":
    main()
