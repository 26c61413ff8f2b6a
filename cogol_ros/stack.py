"""`cogol up`: the node stack as separate processes, started as `ros2 run` would start them.

The process plan (`plan`) is a pure function, so what gets started is testable without ROS. `up` runs
the plan: recorder first (it must see everything), then the belief and policy nodes and the feed, the sim
last; it listens to the `episode` topic, waits for the sim to finish its episodes, and stops the rest with
SIGINT (the recorder closes its bag cleanly on it). Each executable is looked up through the ament index
(`<prefix>/lib/<pkg>/<exe>`, what `ros2 run <pkg> <exe>` runs); without an installed layout it falls back
to `python -m <pkg>.<module>`.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

from cogol_ros.agent_input import AgentInput


@dataclass
class StackConfig:
    """One run of the node stack."""

    checkpoint: str
    """Policy checkpoint (its env and layouts configure every node; its input layout says which nodes run)."""
    env: str = "tracking"
    z: list[float] = field(default_factory=list)
    """z of the sim (empty: drawn from `z_set` per episode)."""
    z_set: str = "test"
    seed: int = 0
    episodes: int = 1
    mode: str = "lockstep"
    rate: float = 0.0
    """Realtime step rate in Hz (0: 1/dt of the env)."""
    action_timeout: float = 0.5
    """Seconds the sim waits for the action of a step before the safe action."""
    input_timeout: float = 0.25
    """Seconds the policy node waits for the situation and belief of a state before the safe action.
    Runs that must equal an offline evaluation exactly set both long: in lockstep a late answer only waits."""
    feed: str | None = None
    """None: the sim's own situation process. "process": a situation_feed node generating from z.
    "file:PATH": a feed replaying a situation file (.npz/.csv)."""
    feed_sequence: int = 0
    """Which sequence of the file a "file:" feed replays (each episode from its start)."""
    record: str | None = None
    """Bag folder to record the control-loop topics into (must not exist)."""
    namespace: str = "/cogol"
    domain_id: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    listeners: dict[str, int] = field(default_factory=dict)
    """Subscribers outside the stack (a monitor, a dashboard) per sim topic, e.g. {"reward": 1}: the sim
    waits for them too before its first step, so they hear the whole run."""

    @cached_property
    def agent_input(self) -> AgentInput:
        """The checkpoint's input layout (read from its header): a belief part means a belief node runs
        and the belief is recorded."""
        from cogol_ros import checkpoint

        _, meta = checkpoint.load(self.checkpoint, kind="policy")
        return AgentInput.from_meta(meta)

    @property
    def uses_belief(self) -> bool:
        return self.agent_input.has("belief")


def executable(pkg: str, exe: str) -> list[str]:
    """The command `ros2 run pkg exe` runs: the ament prefix's lib/<pkg>/<exe>, else `python -m`."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        path = Path(get_package_prefix(pkg)) / "lib" / pkg / exe
        if path.is_file() and os.access(path, os.X_OK):
            return [str(path)]
    except (ImportError, PackageNotFoundError, KeyError, ValueError):
        pass
    return [sys.executable, "-m", f"{pkg}.{exe}"]


def _ros_args(ns: str, params: dict[str, Any]) -> list[str]:
    args = ["--ros-args", "-r", f"__ns:={ns}"]
    for k, v in params.items():
        if isinstance(v, (list, dict)) or k == "env_kwargs":
            v = json.dumps(v) if not isinstance(v, str) else v
            v = f"'{v}'" if k == "env_kwargs" else v
        elif isinstance(v, bool):
            v = "true" if v else "false"
        args += ["-p", f"{k}:={v}"]
    return args


def plan(cfg: StackConfig) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process, in start order."""
    if cfg.mode not in ("lockstep", "realtime"):
        raise ValueError(f"mode must be lockstep or realtime, got {cfg.mode!r}")
    env_kwargs = json.dumps(cfg.env_kwargs) if cfg.env_kwargs else ""
    procs: list[tuple[str, list[str]]] = []
    if cfg.record:
        topics = [*cfg.agent_input.topics, "action", "reward", "episode"]  # what the agent hears, then does
        procs.append(("recorder", executable("sim_node", "recorder") + _ros_args(cfg.namespace, {
            "bag": cfg.record, "topics": topics})))
    if cfg.uses_belief:
        procs.append(("belief_node", executable("policy_node", "belief_node")
                      + _ros_args(cfg.namespace, {"checkpoint": cfg.checkpoint})))
    procs.append(("policy_node", executable("policy_node", "policy_node")
                  + _ros_args(cfg.namespace, {"checkpoint": cfg.checkpoint,
                                              "input_timeout": float(cfg.input_timeout)})))
    external = cfg.feed is not None
    if external:
        feed: dict[str, Any] = {"env": cfg.env, "seed": cfg.seed, "form": "stamped", "start_delay": 60.0,
                                "pace": "state" if cfg.mode == "lockstep" else "rate", "env_kwargs": env_kwargs}
        if cfg.feed == "process":
            feed.update(source="process", z_set=cfg.z_set)
            if cfg.z:
                feed["z"] = [float(v) for v in cfg.z]
        elif cfg.feed.startswith("file:"):
            feed.update(source="file", file=cfg.feed[5:], loop=True, sequence=int(cfg.feed_sequence))
        else:
            raise ValueError(f"feed must be 'process' or 'file:PATH', got {cfg.feed!r}")
        if cfg.rate:
            feed["rate"] = float(cfg.rate)
        procs.append(("situation_feed", executable("sim_node", "situation_feed") + _ros_args(cfg.namespace, feed)))
    rec, bel, feed_n = int(bool(cfg.record)), int(cfg.uses_belief), int(external)
    wait_for = {"state": 1 + rec + feed_n, "situation": 1 + bel + rec, "reward": rec,
                "episode": 1 + rec + (feed_n if cfg.mode == "lockstep" else 0)}
    unknown = set(cfg.listeners) - set(wait_for)
    if unknown:
        raise ValueError(f"listeners: {sorted(unknown)} are not sim topics {sorted(wait_for)}")
    for topic, n in cfg.listeners.items():
        wait_for[topic] += int(n)
    sim: dict[str, Any] = {"env": cfg.env, "z_set": cfg.z_set, "seed": cfg.seed, "episodes": cfg.episodes,
                           "wait_for": ",".join(f"{k}:{v}" for k, v in wait_for.items() if v), "start_delay": 20.0,
                           "settle": 1.0 if cfg.record or cfg.listeners else 0.0,
                           "mode": cfg.mode, "action_timeout": float(cfg.action_timeout),
                           "situation_source": "external" if external else "internal", "env_kwargs": env_kwargs}
    if cfg.z:
        sim["z"] = [float(v) for v in cfg.z]
    if cfg.rate:
        sim["rate"] = float(cfg.rate)
    procs.append(("sim_node", executable("sim_node", "sim_node") + _ros_args(cfg.namespace, sim)))
    return procs


def _wait_ready(node, executor, cfg: StackConfig, procs: dict, deadline: float) -> None:
    """Start the sim only once the agent side is listening: with the sim's first messages lost, a
    realtime run would begin on safe actions."""
    ns = cfg.namespace.rstrip("/")
    need_situation = int(cfg.uses_belief) + 1  # belief node and policy node
    while time.monotonic() < deadline:
        for name, p in procs.items():
            if p.poll() is not None:
                raise RuntimeError(f"{name} exited with code {p.returncode} before the sim started")
        # The policy node advertises `action` only once its inputs have publishers, i.e. after the sim
        # starts; the sim itself waits for it (and for `wait_for`). Here: everyone who listens to the
        # sim's first messages is subscribed.
        ready = (node.count_subscribers(f"{ns}/situation") >= need_situation + int(bool(cfg.record))
                 and (not cfg.record or node.count_subscribers(f"{ns}/reward") >= 1))
        if ready:
            return
        executor.spin_once(timeout_sec=0.1)
    raise TimeoutError("the belief and policy nodes did not come up")


def up(cfg: StackConfig, log: Callable[[str], None] = print, timeout: float = 600.0) -> dict[str, Any]:
    """Run the stack until the sim has finished its episodes; returns the episode end events."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from cogol_ros.contract import parse_episode_event
    from msgs_doc.ros import qos

    env = dict(os.environ)
    if cfg.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(cfg.domain_id)
    os.environ.update({k: v for k, v in env.items() if k == "ROS_DOMAIN_ID"})
    events: list[dict] = []
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("cogol_up", namespace=cfg.namespace, context=ctx)
    seen: set[str] = set()

    def on_episode(msg: String) -> None:
        ev = parse_episode_event(msg.data)
        if ev["event"] == "end" and ev["episode"] not in seen:
            seen.add(ev["episode"])
            events.append(ev)
            log(f"episode {ev['episode']}: return {ev.get('return', float('nan')):.2f} over {ev.get('steps')} steps, "
                f"{ev.get('safe_actions', 0)} safe actions")

    node.create_subscription(String, "episode", on_episode, qos("episode"))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    procs: dict[str, subprocess.Popen] = {}
    try:
        deadline = time.monotonic() + timeout
        steps = plan(cfg)
        for name, argv in steps[:-1]:
            procs[name] = subprocess.Popen(argv, env=env)
        _wait_ready(node, executor, cfg, procs, deadline)
        name, argv = steps[-1]
        procs[name] = subprocess.Popen(argv, env=env)
        sim = procs["sim_node"]
        while sim.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + 3.0
        while len(events) < cfg.episodes and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        if sim.poll() is None:
            raise TimeoutError(f"the sim did not finish {cfg.episodes} episodes within {timeout:.0f} s")
        if sim.returncode != 0:
            raise RuntimeError(f"sim_node exited with code {sim.returncode}")
    finally:
        for name, p in reversed(list(procs.items())):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, p in procs.items():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return {"episodes": events, "returns": [e.get("return") for e in events], "bag": cfg.record,
            "exit_codes": {n: p.returncode for n, p in procs.items()}}
