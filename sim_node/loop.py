"""The simulation loop without ROS: episodes and seeding, action pairing, safe actions, the external feed.

The sim node only turns messages into calls of these classes and their results into messages, so
everything that decides what the sim does is unit-tested without rclpy:

* `SimLoop` owns one environment (`make_vec(env, num_envs=1, autoreset=False)`) and runs episode k of a
  run with seed S as `reset(seed=S + k)`: with the same z and actions it is exactly
  `cogol_ros.learn.evaluate.rollout(env, act, z, episodes=1, seed=S + k)`.
* `ActionGate` decides which action applies to a step: lockstep pairs by the exact stamp of the step,
  realtime takes the newest action for a recent step while it is fresh; otherwise the safe action.
* `SituationQueue` is the external feed: a bounded queue (oldest dropped beyond the bound), taken
  oldest-first (lockstep) or latest (realtime), holding the last value through gaps.

What a feed node publishes into that queue is `sim_node.feed`.
"""
from __future__ import annotations

import json
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from functools import partial
from typing import Any, Sequence

import numpy as np

from cogol_ros.deploy.contract import Rejected, layout, split_tag
from cogol_ros.envs import FeedSource, adapter, get_spec, make_vec, resolve_env

MODES = ("lockstep", "realtime")
SOURCES = ("internal", "external")
Z_STREAM = 1
"""Second word of the seed of the generator that draws a sampled z, so it is independent of the env's."""


@dataclass(frozen=True)
class SimConfig:
    """What one sim run does; the node's parameters of the same names (descriptions: these docstrings)."""

    env: str = "tracking"
    """Short environment name (cogol_ros.envs.ENVS)."""
    z: tuple[float, ...] = ()
    """z of every episode; empty: episode k uses row `episode_z_index(M, seed + k)` of `z_set`."""
    z_set: str = "test"
    """The env's z set that empty `z` samples from."""
    seed: int = 0
    """Episode k resets the env with seed + k (>= 0)."""
    episodes: int = 0
    """Episodes to run, then stop; 0 runs forever."""
    mode: str = "lockstep"
    """"lockstep" (wait for the action of each step) or "realtime" (step at `rate`)."""
    rate: float = 0.0
    """Realtime steps per second; 0 means 1/dt of the env spec."""
    action_timeout: float = 0.5
    """Seconds: lockstep waits this long for an action (and a feed value); realtime actions older are stale."""
    situation_source: str = "internal"
    """"internal" (the env's situation process) or "external" (situation_in / situation_in_raw)."""
    queue_size: int = 1000
    """Bound of the external feed queue; the oldest value is dropped beyond it (counted as queue_drops)."""
    max_stamp_ahead: float = 1.0
    """Seconds a situation_in stamp may be ahead of the sim's clock; a later stamp is rejected ("future")."""
    start_timeout: float = 0.0
    """Seconds to wait at start for a policy and the listeners (`wait_for`, and every subscriber already on
    the graph) before running anyway with safe actions; 0 waits for ever (logging what it waits for)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor arguments of the env, a JSON object (e.g. {"num_skus": 2} for inventory)."""

    RANGES = {"seed": (0, 2**62), "episodes": (0, 2**62), "rate": (0.0, 1e6), "action_timeout": (1e-6, 3600.0),
              "queue_size": (1, 10**7), "max_stamp_ahead": (0.0, 1e9), "start_timeout": (0.0, 1e9)}

    def __post_init__(self):
        env, env_kwargs = resolve_env(self.env, self.env_kwargs)  # the old spelling: inventory, model=lost_sales
        object.__setattr__(self, "env", env)
        object.__setattr__(self, "env_kwargs", env_kwargs)
        spec = get_spec(self.env, **self.env_kwargs)
        object.__setattr__(self, "z", tuple(float(v) for v in self.z))
        if self.z and (len(self.z) != spec.z_dim or not np.all(np.isfinite(self.z))):
            raise ValueError(f"z must be {spec.z_dim} finite values ({', '.join(spec.z_names)}), got {list(self.z)}")
        if self.z_set not in spec.z_sets:  # checked while z is set too: clearing z falls back to it
            raise ValueError(f"z_set {self.z_set!r} is not a z set of {self.env}; known: {', '.join(sorted(spec.z_sets))}")
        for name, low in (("seed", 0), ("episodes", 0), ("queue_size", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be {' or '.join(MODES)}, got {self.mode!r}")
        if self.situation_source not in SOURCES:
            raise ValueError(f"situation_source must be one of {SOURCES}, got {self.situation_source!r}")
        for name in ("rate", "action_timeout", "start_timeout", "max_stamp_ahead"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0 or (name == "action_timeout" and value == 0):
                raise ValueError(f"{name} must be finite and {'> 0' if name == 'action_timeout' else '>= 0'}, "
                                 f"got {value!r}")

    @property
    def step_rate(self) -> float:
        """Realtime steps per second (`rate`, or 1/dt of the env)."""
        return self.rate or 1.0 / get_spec(self.env, **self.env_kwargs).dt

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> SimConfig:
        """From ROS parameter values: `z` a list (or None), `env_kwargs` a JSON object string, numbers of any kind."""
        p = dict(params)
        if "env_kwargs" in p:
            p["env_kwargs"] = parse_json_object(p["env_kwargs"], "env_kwargs")
        if "z" in p:
            z = p["z"]
            # a list (command line), a tuple, an array("d") (set_parameters), or one number
            p["z"] = () if z is None else (z,) if isinstance(z, (int, float, str)) else tuple(z)
        for name in ("rate", "action_timeout", "start_timeout", "max_stamp_ahead"):
            if name in p and isinstance(p[name], (int, float)) and not isinstance(p[name], bool):
                p[name] = float(p[name])
        try:
            return cls(**p)
        except TypeError as e:  # a string where a number belongs
            raise ValueError(str(e)) from None


def parse_json_object(text: str | dict | None, what: str) -> dict[str, Any]:
    """A JSON object parameter ("" means {})."""
    if isinstance(text, dict):
        return dict(text)
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{what}: not JSON: {e}") from e
    if not isinstance(value, dict):
        raise ValueError(f"{what}: expected a JSON object, got {text!r}")
    return value


def episode_z_index(num_rows: int, episode_seed: int) -> int:
    """Which row of the z set an episode with reset seed `episode_seed` uses when z is sampled."""
    return int(np.random.default_rng([episode_seed, Z_STREAM]).integers(num_rows))


class SituationQueue:
    """The external feed: bounded FIFO of situation values, the last value held through gaps."""

    def __init__(self, maxlen: int, counts: dict[str, int], max_ahead_ns: int | None = None):
        self.maxlen, self.counts, self.max_ahead_ns = maxlen, counts, max_ahead_ns
        self._queue: deque[np.ndarray] = deque()
        self._last_stamp: int | None = None
        self.last: np.ndarray | None = None
        """The value most recently taken (held when the feed has nothing new)."""

    def __len__(self) -> int:
        return len(self._queue)

    def push(self, c: np.ndarray, stamp_ns: int | None = None, now_ns: int | None = None) -> None:
        """Queue a checked value; stamped values must have increasing stamps (Rejected "order"/"duplicate")
        no further than `max_ahead_ns` ahead of `now_ns` (Rejected "future", which leaves the order as it
        was: one stamp far ahead never blocks the valid ones after it)."""
        if stamp_ns is not None:
            if now_ns is not None and self.max_ahead_ns is not None and stamp_ns > now_ns + self.max_ahead_ns:
                raise Rejected("future", f"situation_in: stamp {stamp_ns} ns is {(stamp_ns - now_ns) * 1e-9:.3g} s "
                                         f"ahead of the sim's clock (at most {self.max_ahead_ns * 1e-9:g} s)")
            if self._last_stamp is not None and stamp_ns <= self._last_stamp:
                kind = "duplicate" if stamp_ns == self._last_stamp else "order"
                raise Rejected(kind, f"situation_in: stamp {stamp_ns} ns is not after the last one "
                                     f"({self._last_stamp} ns)")
            self._last_stamp = stamp_ns
        self._queue.append(np.array(c, dtype=np.float64))
        if len(self._queue) > self.maxlen:
            self._queue.popleft()
            _count(self.counts, "queue_drops")

    def has_value(self) -> bool:
        """Whether `take` can return anything (a queued or a held value)."""
        return bool(self._queue) or self.last is not None

    def take(self, latest: bool) -> np.ndarray | None:
        """The oldest (lockstep) or the latest (realtime, skipping the rest) queued value; with nothing
        queued the last value again (a counted gap), None if there never was one."""
        if not self._queue:
            if self.last is not None:
                _count(self.counts, "feed_gaps")
            return None if self.last is None else self.last.copy()
        if latest:
            _count(self.counts, "feed_superseded", len(self._queue) - 1)
            self.last = self._queue.pop()
            self._queue.clear()
        else:
            self.last = self._queue.popleft()
        return self.last.copy()


class ActionGate:
    """Which action applies to the current step.

    Lockstep: only an action stamped with the awaited step's stamp, once. Realtime: the newest action
    stamped with one of the recent steps, while it is younger than `timeout_ns`. Every other action is
    Rejected: "stale" (an older step's, or too old), "duplicate", "stamp" (no step has that stamp),
    "tag" (the frame_id is not that step's episode tag).
    """

    def __init__(self, realtime: bool, timeout_ns: int, history: int = 64):
        self.realtime, self.timeout_ns = realtime, timeout_ns
        self._recent: OrderedDict[int, str] = OrderedDict()
        self._history = history
        self.awaited: int | None = None
        self._action: np.ndarray | None = None
        self._action_stamp: int | None = None
        self._action_tag: str | None = None
        self._action_reason: str | None = None
        self.taken_reason: str | None = None
        """Why the action `take` last returned is a safe one its sender marked (frame_id '<tag>|safe:<reason>',
        the policy node's timeout, nonfinite or invalid), or None."""

    def open(self, stamp_ns: int, tag: str) -> None:
        """A new step was published with this stamp and episode tag."""
        self._recent[stamp_ns] = tag
        while len(self._recent) > self._history:
            self._recent.popitem(last=False)
        self.awaited = stamp_ns
        if not self.realtime:
            self._action, self._action_stamp = None, None

    def offer(self, stamp_ns: int, frame_id: str, action: np.ndarray, now_ns: int) -> None:
        """An action stamped `stamp_ns` with header.frame_id `frame_id` (the episode tag, maybe marked safe)."""
        tag, reason = split_tag(frame_id)
        if stamp_ns not in self._recent:
            raise Rejected("stamp", f"action: stamp {stamp_ns} ns answers no recent step")
        if self._recent[stamp_ns] != tag:
            raise Rejected("tag", f"action: frame_id {tag!r} is not the episode tag {self._recent[stamp_ns]!r} "
                                  "of its step")
        if self._action_stamp == stamp_ns:
            raise Rejected("duplicate", f"action: a second action for step {stamp_ns} ns")
        if self.realtime:
            older = self._action_stamp is not None and stamp_ns < self._action_stamp
            if older or now_ns - stamp_ns > self.timeout_ns:
                raise Rejected("stale", f"action: stamp {stamp_ns} ns is older than the action in use or the timeout")
        elif stamp_ns != self.awaited:
            raise Rejected("stale", f"action: stamp {stamp_ns} ns answers an earlier step, not {self.awaited} ns")
        self._action, self._action_stamp, self._action_tag = np.array(action, dtype=np.float64), stamp_ns, tag
        self._action_reason = reason

    def take(self, now_ns: int) -> np.ndarray | None:
        """The action to apply now, or None (apply the safe action). Realtime never carries an action
        over into another episode."""
        self.taken_reason = None
        if self._action is None:
            return None
        if self.realtime and (now_ns - self._action_stamp > self.timeout_ns
                              or self._action_tag != self._recent.get(self.awaited)):
            return None
        self.taken_reason = self._action_reason
        return self._action.copy()


@dataclass
class Episode:
    """Bookkeeping of the running episode (what the begin and end events report)."""

    index: int
    seed: int
    z: np.ndarray
    stamp: int
    """Stamp (ns) of the first step."""
    steps: int = 0
    ret: float = 0.0
    safe_by: dict[str, int] = field(default_factory=lambda: {"sim": 0, "policy": 0})
    """Safe actions applied, by who produced them: the sim (no valid action in time) or the policy node
    (an action marked '|safe:<reason>')."""
    run: str = ""
    """Run id of the sim process: a restarted sim with the same seed gets new tags, so a belief node
    that outlives it still starts a fresh belief."""

    @property
    def safe_actions(self) -> int:
        """Every safe action of the episode, whichever node produced it."""
        return sum(self.safe_by.values())

    @property
    def tag(self) -> str:
        """The episode tag (header.frame_id): the reset seed, and the run id when there is one."""
        return f"ep{self.seed}.{self.run}" if self.run else f"ep{self.seed}"


@dataclass(frozen=True)
class StepResult:
    reward: float
    terms: dict[str, float]
    """Reward terms of the env's info (name -> value), as `evaluate.rollout` sums them."""
    done: bool
    safe: bool
    """Whether a safe action was applied (the sim's, or one the policy marked safe)."""
    topics: dict[str, np.ndarray] = field(default_factory=dict)
    """The values of the env's step topics (`EnvAdapter.step_topics`, e.g. inventory's `action_cmd` and
    `warehouse`), in publishing order; empty for an env without any."""


class SimLoop:
    """One environment run episode after episode, with the bookkeeping the sim node reports."""

    def __init__(self, cfg: SimConfig, counts: dict[str, int] | None = None, run: str = ""):
        self.cfg = cfg
        self.run = run
        self.counts = {} if counts is None else counts
        self.spec = get_spec(cfg.env, **cfg.env_kwargs)
        self.layout = layout(cfg.env, **cfg.env_kwargs)
        self.adapter = adapter(cfg.env, **cfg.env_kwargs)
        self._z_pool = np.asarray([cfg.z]) if cfg.z else self.spec.z_set(cfg.z_set)
        self.env = make_vec(cfg.env, num_envs=1, z=self._z_pool[0], autoreset=False, **cfg.env_kwargs)
        self.external = cfg.situation_source == "external"
        self.realtime = cfg.mode == "realtime"
        self.feed = SituationQueue(cfg.queue_size, self.counts, int(cfg.max_stamp_ahead * 1e9)) \
            if self.external else None
        if self.feed is not None:  # the env takes every c_{t+1} from the feed instead of its process
            self.env.set_situation_source(FeedSource(partial(self.feed.take, latest=self.realtime)))
        self.gate = ActionGate(self.realtime, int(cfg.action_timeout * 1e9))
        self.next_index = 0
        self.episode: Episode | None = None
        self.state = np.zeros(self.spec.state_dim)
        self.situation = np.zeros(self.spec.situation_dim)

    def reconfigure(self, cfg: SimConfig) -> None:
        """Take the settable parameters of `cfg` (z and z_set from the next episode, action_timeout and
        max_stamp_ahead from now); the others must be unchanged."""
        fixed = ("env", "mode", "situation_source", "queue_size", "env_kwargs")
        changed = [k for k in fixed if getattr(cfg, k) != getattr(self.cfg, k)]
        if changed:
            raise ValueError(f"{', '.join(changed)} cannot change while the sim runs")
        self.cfg = cfg
        self.gate.timeout_ns = int(cfg.action_timeout * 1e9)
        if self.feed is not None:
            self.feed.max_ahead_ns = int(cfg.max_stamp_ahead * 1e9)

    @property
    def finished(self) -> bool:
        """All requested episodes have ended (never with episodes = 0)."""
        return self.episode is None and 0 < self.cfg.episodes <= self.next_index

    def feed_ready(self) -> bool:
        """Lockstep waits for a new feed value; internal situations are always ready."""
        return self.feed is None or len(self.feed) > 0

    def can_begin(self) -> bool:
        """An episode can start: internal, or the feed has ever given a value."""
        return self.feed is None or self.feed.has_value()

    def begin(self, stamp_ns: int) -> Episode:
        """Reset for the next episode (seed + k, its z, c_1 from the feed if external); returns it."""
        if self.episode is not None or self.finished:
            raise RuntimeError("begin() while an episode runs or after the last one")
        seed = self.cfg.seed + self.next_index
        self._z_pool = np.asarray([self.cfg.z]) if self.cfg.z else self.spec.z_set(self.cfg.z_set)
        z = self._z_pool[0 if self.cfg.z else episode_z_index(len(self._z_pool), seed)]
        options: dict[str, Any] = {"z": z}
        if self.feed is not None:
            c = self.feed.take(latest=self.realtime)
            if c is None:
                raise RuntimeError("begin() in external mode before the feed gave any situation")
            options["situation"] = c[None]
        obs, _ = self.env.reset(seed=seed, options=options)
        self.state, self.situation = obs["state"][0], obs["situation"][0]
        self.episode = Episode(self.next_index, seed, z.copy(), stamp_ns, run=self.run)
        self.next_index += 1
        _count(self.counts, "episodes")
        return self.episode

    def step(self, action: np.ndarray | None, safe_reason: str | None = None) -> StepResult:
        """Apply `action` (None: the sim's safe action) under the current situation; `safe_reason` says the
        action is a safe one the policy node sent (counted as the policy's)."""
        if self.episode is None:
            raise RuntimeError("step() outside an episode; call begin() first")
        source = "sim" if action is None else "policy" if safe_reason is not None else None
        safe = source is not None
        a = self.spec.safe_action() if action is None else np.asarray(action, dtype=np.float64)
        obs, reward, terminated, truncated, info = self.env.step(a[None])
        self.state, self.situation = obs["state"][0], obs["situation"][0]
        ep = self.episode
        ep.steps += 1
        ep.ret += float(reward[0])
        _count(self.counts, "steps")
        if safe:
            ep.safe_by[source] += 1
            _count(self.counts, "safe_actions")
            _count(self.counts, f"safe_actions_{source}")
        terms = {k: float(v[0]) for k, v in info.items()
                 if isinstance(v, np.ndarray) and v.shape == (1,) and v.dtype.kind == "f"}
        done = bool(terminated[0] or truncated[0])
        one = {k: v[0] for k, v in info.items() if isinstance(v, np.ndarray) and v.ndim >= 1}
        topics = {t.topic: np.array(t.values(one, self.state), dtype=np.float64).ravel()
                  for t in self.adapter.step_topics}
        return StepResult(float(reward[0]), terms, done, safe, topics)

    def end(self) -> Episode:
        """Close the running episode; returns its final bookkeeping."""
        ep, self.episode = self.episode, None
        if ep is None:
            raise RuntimeError("end() outside an episode")
        return ep

    # -- messages in ---------------------------------------------------------------------------
    def read_action(self, names: Sequence[str], effort: Sequence[float]) -> np.ndarray:
        """An action message's values in the env's order, or Rejected (names, nonfinite, empty)."""
        return self.layout.action_from(names, effort)

    def push_situation(self, names: Sequence[str], position: Sequence[float], stamp_ns: int,
                       now_ns: int | None = None) -> None:
        """Queue a stamped feed value (situation_in); with `now_ns`, a stamp more than `max_stamp_ahead` ahead
        of it is Rejected "future"."""
        c = self.layout.situation_from(names, position, "situation_in")
        self._require_feed().push(c, stamp_ns, now_ns)

    def push_situation_raw(self, data: Sequence[float]) -> None:
        """Queue an unstamped feed value (situation_in_raw, channel order)."""
        self._require_feed().push(self.layout.situation_from_raw(data))

    def _require_feed(self) -> SituationQueue:
        if self.feed is None:
            raise RuntimeError("situation feed values given to a sim with situation_source=internal")
        return self.feed


def _count(counts: dict[str, int], key: str, n: int = 1) -> None:
    if n:
        counts[key] = counts.get(key, 0) + n
