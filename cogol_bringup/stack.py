"""`cogol up` and `ros2 launch cogol_bringup cogol.launch.py`: the node stack, from one description.

`processes(cfg)` is the one description of the stack: which nodes run (a pure function of a `StackConfig`
and the agent's input layout), from which package and executable, with which parameters. `plan`
turns it into the argv lists `cogol up` starts (what `ros2 run <pkg> <exe> --ros-args ...` runs: each
executable is looked up through the ament index, `<prefix>/lib/<pkg>/<exe>`, else `python -m`), and the
launch file `cogol_bringup/launch/cogol.launch.py` into launch_ros `Node` actions (`launch_config` reads its
launch arguments, the same names as StackConfig's fields). Neither needs a start order or a delay: the
sim steps only once an active policy and every listener the description names are there
(`wait_for`), and the recorder subscribes the sim's topics only once it hears the agent's outputs
(`after`). `up` starts the processes, waits for the sim to finish its episodes, and stops the rest with
SIGINT (the recorder closes its bag cleanly on it); the launch file shuts down when the sim exits.

The node fields of a StackConfig are the nodes' own configs (`sim_config`, `policy_config`, `feed_config`: the
dataclasses their parameters are declared from), so their defaults and checks are written once, there; what an
env adds (the sim's extra topics, a KPI node) is its `EnvAdapter`. It stands above the node packages (as nav2_bringup
stands above nav2's servers): it reads their pure config modules (`sim_node.loop`, `sim_node.feed`, `policy_node`)
because it describes those nodes, and nothing below imports it.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Callable

from cogol_ros.envs import adapter, resolve_asked_env, resolve_env
from cogol_ros.learn.agent_input import AgentInput
from policy_node import PolicyNodeConfig
from sim_node.feed import FeedConfig
from sim_node.loop import MODES, SimConfig  # noqa: F401  (MODES: the CLI's --mode choices)
from node_runtime.process import LOCK_MEMORY_ENV, RT_PRIORITY_ENV

_NS_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def check_namespace(ns: str) -> str:
    """A ROS namespace as the nodes get it: absolute ("hd" means "/hd", as launch_ros reads it), tokens of
    letters, digits and underscores not starting with a digit, no empty token; ValueError saying what is wrong."""
    if not isinstance(ns, str) or not ns.strip():
        raise ValueError(f"namespace must be a non-empty name like /cogol, got {ns!r}")
    full = ns if ns.startswith("/") else "/" + ns
    if full == "/":
        return full
    tokens = full[1:].rstrip("/").split("/") if not full.endswith("//") else [""]
    bad = [t for t in tokens if not _NS_TOKEN.fullmatch(t)]
    if bad or full.endswith("/"):
        raise ValueError(f"namespace {ns!r} is not a valid ROS namespace: each part between slashes must be "
                         f"letters, digits or underscores, not starting with a digit, e.g. /cogol or /site_2/hd"
                         + (f" (bad part: {bad[0]!r})" if bad else " (no trailing slash)"))
    return full


REALTIME_PRIORITY = 20
"""The SCHED_FIFO priority of the loop's processes in the real-time configuration (`StackConfig.realtime`): above
ordinary and idle work, below the kernel's own threads (ros2_control's examples use 50; 20 leaves room above)."""

PATIENT_TIMEOUTS = {"action_timeout": 10.0, "input_timeout": 5.0}
"""The timeouts of lockstep runs that show what a policy does (`cogol demo`, `cogol reproduce deploy`): on a busy
machine a late answer slows the loop instead of turning into a safe action. The nodes' defaults
(SimConfig.action_timeout, PolicyNodeConfig.input_timeout) are for a robot, and `cogol up` keeps them."""


@dataclass
class StackConfig:
    """One run of the node stack (the launch file's arguments have the same names)."""

    agent: str
    """The file the stack acts with, by its kind (the nodes' `agent` parameter): a policy checkpoint or its export
    (`cogol export`: the nodes run it on numpy or onnxruntime, `backend`), or an agent with its own memory (a rule
    file, .json, or a hindsight policy checkpoint: the policy node runs it alone). Its env and layouts configure every
    node; its input layout says which nodes run."""
    env: str = SimConfig.env
    """The env of the sim (the agent's)."""
    z: list[float] = field(default_factory=list)
    """z of the sim (empty: drawn from `z_set` per episode)."""
    z_set: str = SimConfig.z_set
    """The env's z set that an empty z draws from."""
    seed: int = SimConfig.seed
    """Episode k resets the env with seed + k."""
    episodes: int = 1
    """Episodes the sim runs before the stack stops (>= 1: a stack ends; a sim alone may run for ever)."""
    mode: str = SimConfig.mode
    """lockstep (wait for each action) or realtime (step at rate)."""
    rate: float = SimConfig.rate
    """Realtime step rate in Hz (0: 1/dt of the env)."""
    action_timeout: float = SimConfig.action_timeout
    """Seconds the sim waits for the action of a step before the safe action."""
    input_timeout: float = PolicyNodeConfig.input_timeout
    """Seconds the policy node waits for the situation and belief of a state before the safe action.
    Runs that must equal an offline evaluation exactly set both long (`PATIENT_TIMEOUTS`): in lockstep a late
    answer only waits."""
    feed: str | None = None
    """None: the sim's own situation process. "process": a situation_feed node generating from z.
    "file:PATH": a feed replaying a situation file (.npz/.csv)."""
    feed_sequence: int = 0
    """Which sequence of the file a "file:" feed replays (each episode from its start)."""
    record: str | None = None
    """Bag folder to record the control-loop topics into (must not exist)."""
    namespace: str = "/cogol"
    """ROS namespace of every node ("hd" is taken as "/hd")."""
    domain_id: int | None = None
    """ROS_DOMAIN_ID of the processes (None: the environment's)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor arguments of the env (the agent's)."""
    compose: bool = False
    """Run the belief and policy nodes in one process (`policy_node agent`): the belief goes to the policy
    without a DDS hop (a checkpoint without a belief runs the policy node alone either way)."""
    rt_priority: int = 0
    """SCHED_FIFO priority (1-99) of the control loop's processes (sim, belief, policy, agent), as ros2_control
    runs its loop thread; 0: the default scheduler. For a real-time stack on a shared machine: the loop then
    preempts every ordinary task. It needs CAP_SYS_NICE or an rtprio limit (`ulimit -r`); a node without it
    warns and runs on the default scheduler."""
    backend: str = PolicyNodeConfig.backend
    """The belief and policy nodes' inference runtime (their `backend` parameter; the composed agent's too): torch
    (a .safetensors checkpoint), onnx (an export on onnxruntime), numpy (an export on numpy alone) or auto (torch
    for a checkpoint; for an export onnx where onnxruntime is installed, else numpy). One that cannot run the agent
    is refused before any node starts (a rule file runs on its own: auto only)."""
    realtime: bool = False
    """The stack's real-time configuration, one switch (`cogol up EXPORT --realtime`, launch `realtime:=true`): the
    belief and policy nodes in one process (`compose`), on the export's graphs (`backend`: numpy alone or
    onnxruntime; a .safetensors is refused with the command that exports it), the loop's processes on SCHED_FIFO
    `REALTIME_PRIORITY` (or `rt_priority` where given) and with their memory locked (mlockall, where permitted: else
    a warning). The sim's mode is its own: `--mode realtime --rate 100` steps at 100 Hz, lockstep waits for each
    action (docs/benchmarks.md measures both)."""
    fleet: str | None = None
    """A company's series through one stack (`cogol up AGENT --fleet FILE`, launch `fleet:=FILE`): a company CSV
    (date, warehouse, sku, quantity; `cogol_ros.data.company`) or generate:W,S,D[,SEED[,JOINS[,LEAVES]]]. The
    stack is then the fleet sim (`sim_node fleet_sim`) and one fleet agent (`policy_node fleet_agent`) running the
    agent (a lost-sales agent file) for every series, plus the recorder with `record`; `episodes` is 1 (the
    company's days), `seed`, `z`, `feed` and `compose` do not apply."""
    fleet_days: int = 0
    """Days of the company a fleet run steps (0: all)."""
    listeners: dict[str, int] = field(default_factory=dict)
    """Subscribers outside the stack (a monitor, a dashboard) per topic, e.g. {"reward": 1, "action": 1}: the node
    that publishes the topic waits for them too before its first message of it (the sim before its first step,
    the policy before its first action, the belief node before its first belief), so they hear the whole run;
    an undeclared listener hears from whenever discovery happens to match it (the control topics are volatile)."""

    def __post_init__(self):
        self.namespace = check_namespace(self.namespace)
        self.env, self.env_kwargs = resolve_env(self.env, self.env_kwargs)  # the old spelling: model=lost_sales
        for name, low in (("episodes", 1), ("feed_sequence", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
        if isinstance(self.rt_priority, bool) or not isinstance(self.rt_priority, int) \
                or not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority must be an integer 0..99 (0: the default scheduler), got "
                             f"{self.rt_priority!r}")
        if not isinstance(self.realtime, bool):
            raise ValueError(f"realtime must be true or false, got {self.realtime!r}")
        if self.realtime:
            from cogol_ros.learn.onnx_policy import is_export

            if not is_export(self.agent) and not self.is_rule:
                raise ValueError(f"realtime runs the belief and policy nodes on the checkpoint's ONNX export, and "
                                 f"{self.agent} is none: `cogol export {self.agent} --out DIR`, then give DIR")
            self.compose, self.rt_priority = True, self.rt_priority or REALTIME_PRIORITY
        for name in ("rate", "action_timeout", "input_timeout"):  # the node configs check the values
            if isinstance(getattr(self, name), bool) or not isinstance(getattr(self, name), (int, float)):
                raise ValueError(f"{name} must be a number, got {getattr(self, name)!r}")
        if self.domain_id is not None and (isinstance(self.domain_id, bool) or not isinstance(self.domain_id, int)
                                           or not 0 <= self.domain_id <= 232):
            raise ValueError(f"domain_id must be an integer in 0..232 (the ports DDS derives from it; 0..101 "
                             f"never meet the OS's ephemeral ports), got {self.domain_id!r}")
        if self.feed is not None and self.feed != "process" and not str(self.feed).startswith("file:"):
            raise ValueError(f"feed must be 'process' or 'file:PATH', got {self.feed!r}")
        if self.record is not None and Path(self.record).exists():
            raise ValueError(f"record: {self.record} exists; a bag is written into a new folder")
        if not Path(self.agent).is_file() and not Path(self.agent).is_dir():
            raise ValueError(f"agent {self.agent} is neither a file nor an export folder")
        if self.fleet is not None:  # its own nodes and their checks (env_kwargs: the fleet's economics)
            return self._check_fleet()
        self.sim_config(), self.policy_config(), self.feed_config()  # each node's own checks, before any start
        self._check_backend()
        self._check_agent_fits_sim()

    def fleet_config(self):
        """The fleet sim's configuration of this run (`sim_node.fleet_loop.FleetSimConfig`), or None: no fleet."""
        if self.fleet is None:
            return None
        from sim_node.fleet_loop import FleetSimConfig

        kw = {k: v for k, v in self.env_kwargs.items() if k in ("lead_time", "holding_cost", "penalty", "warmup",
                                                                  "max_lead_time", "cycle")}
        if "lost_sales_penalty" in self.env_kwargs:
            kw.setdefault("penalty", float(self.env_kwargs["lost_sales_penalty"]))
        # a day of 10,000 series (and a rule's first tuning) takes longer than a robot's step: the fleet's own wait,
        # unless one was given
        timeout = FleetSimConfig.action_timeout if self.action_timeout == SimConfig.action_timeout else self.action_timeout
        return FleetSimConfig(fleet=self.fleet, days=int(self.fleet_days), action_timeout=float(timeout), **kw)

    def _check_fleet(self) -> None:
        """A fleet runs one lost-sales agent file (a rule or learned checkpoint) on a company that exists."""
        from cogol_ros.inventory.agent_files import is_agent_file

        if self.feed is not None or self.compose or self.realtime or self.backend != "auto":
            raise ValueError("fleet: feed, compose, realtime and backend are for the one-warehouse stack")
        if not is_agent_file(self.agent) or self.agent_meta.get("env") != "lost_sales":
            raise ValueError(f"fleet: {self.agent} is not a lost-sales agent file (a rule .json or a learned "
                             "lost-sales checkpoint, e.g. cogol_ros/assets/lost_sales_scaled.safetensors)")
        if not str(self.fleet).startswith("generate:") and not Path(self.fleet).is_file():
            raise ValueError(f"fleet: {self.fleet} is no company file (a CSV, or generate:W,S,D[,SEED[,JOINS[,LEAVES]]])")
        self.fleet_config()

    def _check_backend(self) -> None:
        """The backend runs the agent here, else one ValueError saying what to give, before any node starts (the
        nodes would refuse it at configure, each on its own): an export's backend on an export, torch on a checkpoint, onnx where
        onnxruntime is installed; an agent with its own memory (a rule file) takes none."""
        from cogol_ros.learn import backends

        if self.backend == "auto":
            return
        if self.is_rule:
            raise ValueError(f"backend {self.backend}: {self.agent} is an agent with its own memory, which the policy "
                             f"node runs itself: give no backend (auto)")
        kind = backends.resolve(self.agent, self.backend)  # ValueError naming the file to give instead
        if kind == "onnx" and not backends.onnxruntime_installed():
            raise ValueError(f"backend onnx: onnxruntime is not installed here: give backend numpy (the same export "
                             f"on numpy alone), or install onnxruntime")

    def sim_config(self) -> SimConfig:
        """The sim node's configuration of this run."""
        return SimConfig(env=self.env, z=tuple(self.z), z_set=self.z_set, seed=self.seed, episodes=self.episodes,
                         mode=self.mode, rate=float(self.rate), action_timeout=float(self.action_timeout),
                         situation_source="internal" if self.feed is None else "external",
                         env_kwargs=dict(self.env_kwargs))

    def policy_config(self) -> PolicyNodeConfig:
        """The policy node's configuration of this run."""
        return PolicyNodeConfig(agent=self.agent, backend=self.backend, input_timeout=float(self.input_timeout))

    def feed_config(self) -> FeedConfig | None:
        """The situation feed node's configuration of this run (None: no feed, the sim's own process)."""
        if self.feed is None:
            return None
        common = {"env": self.env, "seed": self.seed, "form": "stamped", "rate": float(self.rate),
                  "pace": "state" if self.mode == "lockstep" else "rate", "env_kwargs": dict(self.env_kwargs)}
        if self.feed == "process":
            return FeedConfig(source="process", z=tuple(self.z), z_set=self.z_set, **common)
        return FeedConfig(source="file", file=self.feed[5:], loop=True, sequence=self.feed_sequence, **common)

    @cached_property
    def agent_input(self) -> AgentInput:
        """The checkpoint's input layout (read from its header): a belief part means a belief node runs
        and the belief is recorded."""
        if self.is_rule:
            from cogol_ros.inventory.agent_files import load_agent_file

            return load_agent_file(self.agent).input  # a rule acts on (state, situation)
        return AgentInput.from_meta(self.agent_meta)  # a checkpoint, or its export (`cogol export`)

    @cached_property
    def agent_meta(self) -> dict[str, Any]:
        """The description of what the policy node runs: its env, env_kwargs and channel names (a checkpoint's
        header, an export's metadata, a rule file's; neither torch nor onnxruntime is imported for it)."""
        if self.is_rule:
            from cogol_ros.inventory.agent_files import load_agent_file

            return load_agent_file(self.agent).meta
        from cogol_ros.learn.backends import read_meta

        return read_meta(self.agent)

    def _check_agent_fits_sim(self) -> None:
        """The agent was made for the env and the message layout the sim will run, else one ValueError naming both,
        before anything starts: the belief and policy nodes would refuse the sim's first episode
        (`policy_node.sim_check`) and the sim step on safe actions to the end. The env first (its kwargs are the
        checkpoint's by default, and another env would refuse them for a reason that hides the real one); then the
        layouts the sim's env_kwargs and the checkpoint's give. A sim whose env_kwargs its env refuses is left to the
        sim, whose one FATAL line says which."""
        from cogol_ros.deploy.contract import layout
        from policy_node.sim_check import layout_names

        meta, what = self.agent_meta, "rule file" if self.is_rule else "checkpoint"
        if meta["env"] != self.env:
            raise ValueError(f"env mismatch: {what} {self.agent} is for the {meta['env']} env, but the sim would "
                             f"run {self.env}: give a {self.env} {what}, or env {meta['env']} (the {what}'s, what `cogol up` and the "
                             f"launch file take when env is not given)")
        try:
            sim = layout_names(layout(self.env, **self.env_kwargs))
        except (TypeError, ValueError, KeyError):
            return
        ours = layout_names(layout(meta["env"], **meta.get("env_kwargs", {})))
        if sim != ours:
            diff = "; ".join(f"{k}: the sim {sim[k]}, the {what} {ours[k]}" for k in sim if sim[k] != ours[k])
            raise ValueError(f"layout mismatch: with env_kwargs {self.env_kwargs} the {self.env} sim's messages are not "
                             f"the ones {what} {self.agent} was made for ({diff}): run it with its own env_kwargs "
                             f"({meta.get('env_kwargs', {})}) or give a {what} of that layout")

    @property
    def is_rule(self) -> bool:
        """The agent keeps its own memory (a classical rule file, .json, or a hindsight policy checkpoint:
        `cogol_ros.inventory.agent_files`), not a `Policy` checkpoint: the policy node runs it alone, stepped."""
        from policy_node import agent_kind

        return agent_kind(self.agent) == "rule"

    @property
    def uses_belief(self) -> bool:
        return self.agent_input.has("belief")


@dataclass(frozen=True)
class Process:
    """One node of the stack: what `ros2 run package executable --ros-args -r __ns:=namespace -p ...` starts."""

    name: str
    package: str
    executable: str
    parameters: dict[str, Any]
    env: dict[str, str] = field(default_factory=dict)
    """Environment variables the process gets beyond the launcher's (the loop's scheduling priority)."""


FLEET_RECORDED = ("fleet_series", "fleet_action", "fleet_outcome", "fleet_kpi", "episode")
"""What a fleet run's recorder keeps: everything `cogol report` reads of it (not the states: megabytes a day at
10,000 series, and the outcomes say what the days did)."""


def fleet_processes(cfg: StackConfig) -> list[Process]:
    """The fleet stack: recorder (with `record`), the fleet agent and the fleet sim; the sim waits for every one."""
    f = cfg.fleet_config()
    out: list[Process] = []
    rec = int(bool(cfg.record))
    if rec:
        out.append(Process("recorder", "sim_node", "recorder", {"bag": cfg.record, "topics": list(FLEET_RECORDED),
                                                                 "after": ["fleet_action"]}))
    outside = int(cfg.listeners.get("fleet_action", 0))
    out.append(Process("fleet_agent", "policy_node", "fleet_agent",
                       {"agent": cfg.agent, "wait_for": f"fleet_action:{1 + rec + outside}"}))
    wait = {"fleet_series": 1 + rec, "fleet_state": 1, "fleet_outcome": rec, "fleet_kpi": rec,
            "episode": rec + int(cfg.listeners.get("episode", 0))}
    for topic, n in cfg.listeners.items():
        if topic not in ("fleet_action", "episode"):
            wait[topic] = wait.get(topic, 0) + int(n)
    sim = {"fleet": f.fleet, "days": f.days, "lead_time": f.lead_time, "holding_cost": f.holding_cost,
           "penalty": f.penalty, "warmup": f.warmup, "max_lead_time": f.max_lead_time, "cycle": f.cycle,
           "action_timeout": f.action_timeout, "wait_for": ",".join(f"{k}:{v}" for k, v in wait.items() if v)}
    out.append(Process("sim_node", "sim_node", "fleet_sim", sim))  # named sim_node: its exit ends the stack
    if cfg.rt_priority:
        out = [dataclasses.replace(p, env={RT_PRIORITY_ENV: str(cfg.rt_priority)}) if p.name != "recorder" else p
               for p in out]
    return out


def processes(cfg: StackConfig) -> list[Process]:
    """The stack's nodes and their parameters (recorder, belief, policy, feed, the env's monitors, sim: any start
    order works), the parameters taken from each node's config of the run (a fleet run: `fleet_processes`)."""
    if cfg.fleet is not None:
        return fleet_processes(cfg)
    env_kwargs = json.dumps(cfg.env_kwargs) if cfg.env_kwargs else ""
    sim_cfg, policy_cfg, feed_cfg, env = cfg.sim_config(), cfg.policy_config(), cfg.feed_config(), adapter(cfg.env, **cfg.env_kwargs)
    out: list[Process] = []
    agent_out = (["belief"] if cfg.uses_belief else []) + ["action"]
    if cfg.record:
        # what the agent hears, then does; the env's step topics (inventory: the orders placed, the day's
        # per-SKU terms) and what its monitors publish (live KPIs)
        topics = [*cfg.agent_input.topics, "action", "reward", "episode", *env.step_topic_names,
                  *(t for m in env.monitors for t in m.publishes)]
        out.append(Process("recorder", "sim_node", "recorder", {"bag": cfg.record, "topics": topics,
                                                                 "after": agent_out}))
    policy = {"agent": policy_cfg.agent, "backend": policy_cfg.backend, "input_timeout": policy_cfg.input_timeout}
    # the volatile control topics: the first belief and action wait for the subscribers that must hear them
    rec = int(bool(cfg.record))
    outside = {t: int(cfg.listeners.get(t, 0)) for t in agent_out}  # the launcher's listeners of the agent's topics
    policy["wait_for"] = f"action:{1 + rec + outside['action']}"  # the sim, a recorder, outside listeners
    if cfg.uses_belief and cfg.compose:  # belief_node and policy_node, one process: the belief is handed over
        out.append(Process("agent", "policy_node", "agent",
                           {**policy, "wait_for": f"belief:{rec + outside['belief']},{policy['wait_for']}"}))
    else:
        if cfg.uses_belief:
            out.append(Process("belief_node", "policy_node", "belief_node",
                               {"agent": cfg.agent, "backend": policy_cfg.backend,
                                "wait_for": f"belief:{1 + rec + outside['belief']}"}))
        out.append(Process("policy_node", "policy_node", "policy_node", policy))
    if feed_cfg is not None:
        f = feed_cfg
        feed: dict[str, Any] = {"env": f.env, "seed": f.seed, "form": f.form, "pace": f.pace, "env_kwargs": env_kwargs}
        if f.source == "process":
            feed.update(source="process", z_set=f.z_set)
            if f.z:
                feed["z"] = list(f.z)
        else:
            feed.update(source="file", file=f.file, loop=f.loop, sequence=f.sequence)
        if f.rate:
            feed["rate"] = f.rate
        out.append(Process("situation_feed", "sim_node", "situation_feed", feed))
    for m in env.monitors:  # e.g. inventory's live KPIs from the sim's warehouse and reward topics
        out.append(Process(m.name, m.package, m.executable, {"env": cfg.env, "env_kwargs": env_kwargs}))
    s = sim_cfg
    rec, bel, feed_n = int(bool(cfg.record)), int(cfg.uses_belief), int(feed_cfg is not None)
    composed = int(cfg.uses_belief and cfg.compose)  # its policy node takes c_t from the belief node beside it
    # every subscriber the stack starts, so that "matched >= n" means all of them: the episode topic also has the
    # policy's and the belief node's (they reset on it), which a count without them let stand in for a recorder or
    # the launcher not matched yet (who then missed the run's first or only episode events)
    wait_for = {"state": 1 + rec + feed_n, "situation": 1 - composed + bel + rec, "reward": rec,
                "episode": rec + (feed_n if s.mode == "lockstep" else 0) + 1 + bel}
    wait_for.update(dict.fromkeys(env.step_topic_names, rec))
    for m in env.monitors:
        for topic in m.listens:
            wait_for[topic] += 1
    unknown = set(cfg.listeners) - set(wait_for) - set(agent_out)
    if unknown:
        raise ValueError(f"listeners: {sorted(unknown)} are not sim topics {sorted(wait_for)} nor the agent's "
                         f"{agent_out}")
    for topic, n in cfg.listeners.items():
        if topic in wait_for:
            wait_for[topic] += int(n)
    sim: dict[str, Any] = {"env": s.env, "z_set": s.z_set, "seed": s.seed, "episodes": s.episodes,
                           "wait_for": ",".join(f"{k}:{v}" for k, v in wait_for.items() if v),
                           "mode": s.mode, "action_timeout": s.action_timeout, "situation_source": s.situation_source,
                           "env_kwargs": env_kwargs}
    if s.z:
        sim["z"] = list(s.z)
    if s.rate:
        sim["rate"] = s.rate
    out.append(Process("sim_node", "sim_node", "sim_node", sim))
    if cfg.rt_priority or cfg.realtime:
        rt = {RT_PRIORITY_ENV: str(cfg.rt_priority)} if cfg.rt_priority else {}
        rt.update({LOCK_MEMORY_ENV: "1"} if cfg.realtime else {})
        out = [dataclasses.replace(p, env=rt) if p.name in LOOP_PROCESSES else p for p in out]
    return out


LOOP_PROCESSES = ("sim_node", "belief_node", "policy_node", "agent")
"""The processes on the control loop's path: the ones `rt_priority` schedules."""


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


def ros_args(ns: str, params: dict[str, Any]) -> list[str]:
    """`--ros-args -r __ns:=ns -p k:=v ...` with values as the command line's YAML reads them back."""
    args = ["--ros-args", "-r", f"__ns:={ns}"]
    for k, v in params.items():
        if isinstance(v, (list, dict)) or k == "env_kwargs":
            v = json.dumps(v) if not isinstance(v, str) else v
            v = f"'{v}'" if k == "env_kwargs" else v
        elif isinstance(v, bool):
            v = "true" if v else "false"
        args += ["-p", f"{k}:={v}"]
    return args


def command(cfg: StackConfig, p: Process) -> list[str]:
    """The argv that starts process `p` of the stack."""
    return executable(p.package, p.executable) + ros_args(cfg.namespace, p.parameters)


def plan(cfg: StackConfig) -> list[tuple[str, list[str]]]:
    """(name, argv) of every process of `processes(cfg)`, in its order."""
    return [(p.name, command(cfg, p)) for p in processes(cfg)]


LAUNCH_ONLY = ("domain_id", "listeners")
"""StackConfig fields that are no launch arguments (the launch's environment sets ROS_DOMAIN_ID)."""

LAUNCH_ALIASES = {"checkpoint": "agent"}
"""Deprecated launch arguments and the argument each stands for (`checkpoint:=FILE` is `agent:=FILE`)."""


def launch_config(args: dict[str, str], warn: Callable[[str], None] | None = None) -> StackConfig:
    """A StackConfig from launch arguments (all strings, as `ros2 launch ... name:=value` gives them):
    z "[3.0]" or "3.0,1.0" or "" ; record "" or "false" for none; feed "" for none; env and env_kwargs
    default to the agent's (a policy checkpoint's; a rule file's: agent:=rule.json, as `cogol up RULE.json`; or an
    export's: agent:=DIR of `cogol export`, the nodes on numpy or onnxruntime: backend:=). A deprecated alias
    (`LAUNCH_ALIASES`) is read as its argument, with one warning through `warn` (default: stderr); given with it, it
    is a ValueError."""
    from cogol_ros.learn.backends import read_meta

    a = {k: v for k, v in args.items() if v is not None}
    for old, new in LAUNCH_ALIASES.items():
        if a.get(old, "") != "":
            if a.get(new, "") != "":
                raise ValueError(f"give {new}:=FILE only: {old}:= is its deprecated alias, and both were given")
            (warn or (lambda m: print(m, file=sys.stderr)))(f"launch argument {old}:= is deprecated: give "
                                                             f"{new}:={a[old]}")
            a[new] = a[old]
        a.pop(old, None)
    if not a.get("agent"):
        raise ValueError("launch argument agent:=FILE is required (a policy checkpoint, its export or a rule file)")
    from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file

    if is_agent_file(a["agent"]):  # a rule file (or hindsight policy), as `cogol up` takes it: the policy node runs it
        meta = load_agent_file(a["agent"]).meta
    else:
        meta = read_meta(a["agent"])  # a checkpoint, or its export
    z_text = a.get("z", "").strip().strip("[]")
    kw: dict[str, Any] = {"agent": a["agent"], "env": resolve_asked_env(a.get("env") or meta["env"], meta["env"]),
                          "z": [float(v) for v in z_text.split(",") if v.strip()],
                          "env_kwargs": json.loads(a["env_kwargs"]) if a.get("env_kwargs") else
                          dict(meta.get("env_kwargs", {}))}
    for name, conv in (("z_set", str), ("seed", int), ("episodes", int), ("mode", str), ("rate", float),
                       ("action_timeout", float), ("input_timeout", float), ("feed_sequence", int),
                       ("namespace", str), ("rt_priority", int), ("backend", str)):
        if a.get(name, "") != "":
            try:
                kw[name] = conv(a[name])
            except ValueError:
                raise ValueError(f"launch argument {name}:={a[name]!r} is not a {conv.__name__}") from None
    for name in ("feed", "record", "fleet"):
        v = a.get(name, "")
        kw[name] = None if v.lower() in ("", "false", "none") else v
    if a.get("fleet_days", "") != "":
        kw["fleet_days"] = int(a["fleet_days"])
    for name in ("compose", "realtime"):
        flag = a.get(name, "").lower()
        if flag not in ("", "true", "false"):
            raise ValueError(f"launch argument {name}:={a[name]!r} is not true or false")
        kw[name] = flag == "true"
    return StackConfig(**kw)


STOP_WAIT_S = 20.0
"""Seconds `up` waits for its nodes to exit after forwarding a stop signal before it kills them (SIGKILL): longer
than a node's own stop watchdog (`node_runtime.process.STOP_GRACE_S`, 15 s), so a node normally ends itself."""
PARENT_ENV = "COGOL_STOP_WITH_PARENT"
"""What the launchers set, to their own pid, for the nodes they start: a node whose launcher is gone (killed
with -9 included) stops (`node_runtime.process.watch_parent`; the same name, here without importing rclpy)."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
"""Signals `up` forwards to its nodes (Ctrl-C, a supervisor's stop, a closed terminal) before it exits with
128 + the signal."""


def exit_code(returncode: int) -> int:
    """A process's exit status as a shell reports it: a signal's death (Popen's -N) is 128 + N."""
    return 128 - returncode if returncode < 0 else returncode


def exit_meaning(code: int) -> str:
    """What a node's exit code says (`node_runtime.process`: 1 failed at its job, 2 could not start, 128 + N a
    signal or a stop its watchdog forced)."""
    if code == 0:
        return "a clean exit"
    if code == 1:
        return "it failed at its job: its ERROR line above says what"
    if code == 2:
        return "it could not start: its FATAL line above says why"
    if code > 128:
        try:
            return f"{signal.Signals(code - 128).name}: killed, or its stop had to be forced"
        except ValueError:
            pass
    return "see its log above"


@dataclass(frozen=True)
class ExitDecision:
    """What one node's exit means for the whole stack: `cogol up` and the launch file both follow it."""

    stop: bool
    """Shut the stack down."""
    code: int
    """The stack's exit code if this exit ends it."""
    message: str
    failed: bool
    """The exit is a failure (the stack's exit code is then non-zero)."""
    node: str = ""


def on_process_exit(name: str, returncode: int, stopping: bool = False) -> ExitDecision:
    """The stack's answer to `name` exiting with `returncode`: while it runs, the sim's exit ends the stack with
    the sim's code (0: it ran its episodes), another node's non-zero exit ends it with that node's code (the sim
    would wait for it for ever), another node's clean exit (a feed whose replay ran out) changes nothing;
    `stopping` (the stack is being stopped), a non-zero exit is still a failure (a recorder that lost part of
    its bag, a node that had to be killed)."""
    code = exit_code(returncode)
    if code == 0:
        message = "the sim finished its episodes" if name == "sim_node" and not stopping else f"{name} exited"
        return ExitDecision(name == "sim_node", 0, message, False, name)
    when = " at the stop" if stopping else "" if name == "sim_node" else " before the sim finished"
    return ExitDecision(True, code, f"{name} exited with code {code} ({exit_meaning(code)}){when}", True, name)


class StackError(RuntimeError):
    """The stack ended in a failure (a node's, a timeout) or was stopped by a signal. `code` is the exit code
    `cogol up` gives (the failing node's, 128 + the signal); `result` what the run got before (as `up` returns)."""

    def __init__(self, message: str, code: int, result: dict[str, Any]):
        super().__init__(message)
        self.code, self.result = code, result


def up(cfg: StackConfig, log: Callable[[str], None] = print, timeout: float = 600.0,
       ignore_signals_after: bool = False) -> dict[str, Any]:
    """Run the stack until the sim has finished its episodes; returns the episode end events, the bag and each
    node's exit code. Any other end raises StackError with the exit code it means (`on_process_exit`): a node
    that failed (the sim's code when it is the sim; a recorder that lost part of its bag, 1, reported with the
    messages kept and dropped), the timeout, or a stop signal (SIGINT, SIGTERM, SIGHUP: forwarded to every node,
    which then closes cleanly; a node still running after STOP_WAIT_S is killed; code 128 + the signal). A stop
    signal repeated while the nodes stop (a second Ctrl-C) is logged and ignored, as `ros2 launch` does: it neither
    kills a node that stops cleanly nor changes the exit code (a run that ended by itself keeps its own). The nodes
    get PARENT_ENV: killed with -9, this process leaves no node behind. `ignore_signals_after`: leave the stop
    signals ignored when this returns (a process that only reports and exits then: `cogol up`), instead of putting
    the previous handlers back."""
    import threading

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import String

    from cogol_ros.deploy.contract import parse_episode_event
    from msgs_doc.ros import qos
    from node_runtime.process import fast_discovery

    fast_discovery()  # this process's participant, made before the nodes', announces itself while they start
    # this process listens to the episode events too: the sim waits for it like for any listener
    cfg = dataclasses.replace(cfg, listeners={**cfg.listeners, "episode": cfg.listeners.get("episode", 0) + 1})
    env = dict(os.environ, **{PARENT_ENV: str(os.getpid())})
    if cfg.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(cfg.domain_id)
    os.environ.update({k: v for k, v in env.items() if k == "ROS_DOMAIN_ID"})
    signals: list[int] = []
    main_thread = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, lambda signum, frame: signals.append(signum)) for s in STOP_SIGNALS} \
        if main_thread else {}
    events: list[dict] = []
    statuses: dict[str, DiagnosticStatus] = {}
    ctx = rclpy.Context()
    node = executor = None
    procs: dict[str, subprocess.Popen] = {}
    codes: dict[str, int] = {}
    failure: ExitDecision | None = None
    result = {"episodes": events, "returns": [], "bag": cfg.record, "exit_codes": codes}
    try:
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("cogol_up", namespace=cfg.namespace, context=ctx)
        seen: set[str] = set()

        def on_episode(msg: String) -> None:
            ev = parse_episode_event(msg.data)
            if ev["event"] == "end" and ev["episode"] not in seen:
                seen.add(ev["episode"])
                events.append(ev)
                log(f"episode {ev['episode']}: return {ev.get('return', float('nan')):.2f} over {ev.get('steps')} "
                    f"steps, {ev.get('safe_actions', 0)} safe actions {ev.get('safe_actions_by', {})}")

        def on_status(msg: DiagnosticArray) -> None:  # a node's failure at its job, reported once as it happens
            for st in msg.status:
                if st.name.startswith(cfg.namespace.rstrip("/") + "/"):
                    if st.level == DiagnosticStatus.ERROR and (st.name not in statuses
                                                               or statuses[st.name].level != DiagnosticStatus.ERROR):
                        log(f"{st.name}: {st.message}" + ("; the run goes on" if codes.get("sim_node") is None else ""))
                    statuses[st.name] = st

        node.create_subscription(String, "episode", on_episode, qos("episode"))
        node.create_subscription(DiagnosticArray, "/diagnostics", on_status, qos("/diagnostics"))
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        for p in processes(cfg):  # no order needed: the sim waits for the others (see `processes`)
            if not signals:
                procs[p.name] = subprocess.Popen(command(cfg, p), env={**env, **p.env})
        while not signals and failure is None and "sim_node" not in codes:
            for name, p in procs.items():
                if name not in codes and p.poll() is not None:
                    codes[name] = exit_code(p.returncode)
                    decision = on_process_exit(name, p.returncode)
                    if decision.failed:
                        failure = decision
            if time.monotonic() > deadline:
                failure = ExitDecision(True, 1, f"the sim did not finish {cfg.episodes} episodes within "
                                                f"{timeout:.0f} s", True)
            executor.spin_once(timeout_sec=0.1)
        end = time.monotonic() + 3.0
        while failure is None and not signals and len(events) < cfg.episodes and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    finally:
        stop_with, asked = (signals[0] if signals else signal.SIGINT), len(signals)  # SIGINT: bags close on it
        for name, p in procs.items():
            if p.poll() is None:
                p.send_signal(stop_with)
        give_up = time.monotonic() + STOP_WAIT_S
        while any(p.poll() is None for p in procs.values()) and time.monotonic() < give_up:
            if len(signals) > asked:  # a repeat (a second Ctrl-C, a supervisor's retry) changes nothing of the stop
                log(f"{signal.Signals(signals[asked]).name} again while the nodes stop: ignored (they are killed "
                    f"{STOP_WAIT_S:g} s after the stop began if still running; kill -9 of this process stops them too)")
                del signals[asked:]
            if executor is not None:
                executor.spin_once(timeout_sec=0.1)  # the nodes' last statuses (the recorder's counts)
            else:
                time.sleep(0.1)
        del signals[asked:]  # what came during the stop is not what stopped the run: the exit code stays its own
        for name, p in procs.items():
            if p.poll() is None:
                log(f"{name} still ran {STOP_WAIT_S:g} s after {signal.Signals(stop_with).name}: killing it")
                p.kill()
                p.wait()
            codes.setdefault(name, exit_code(p.returncode))
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for s, handler in previous.items():  # (the CLI ignores them from here: its process only reports and exits)
            signal.signal(s, signal.SIG_IGN if ignore_signals_after else handler)
    result["returns"] = [e.get("return") for e in events]
    if signals:
        name = signal.Signals(signals[0]).name
        raise StackError(f"stopped by {name}: the nodes were stopped ({_codes(codes)})", 128 + signals[0], result)
    if failure is None:  # every node's exit at the stop: a recorder that lost part of its bag is a failure
        failure = next((on_process_exit(n, c, stopping=True) for n, c in codes.items() if c != 0), None)
    if failure is not None:
        detail = _node_report(failure, statuses, cfg)
        raise StackError(failure.message + (f"; {detail}" if detail else ""), failure.code, result)
    return result


def _codes(codes: dict[str, int]) -> str:
    return ", ".join(f"{n} {c}" for n, c in codes.items())


def _node_report(failure: ExitDecision, statuses: dict, cfg: StackConfig) -> str:
    """What the failed node said about itself on /diagnostics (the recorder: its bag, messages kept and dropped)."""
    from diagnostic_msgs.msg import DiagnosticStatus

    for name, st in statuses.items():
        if st.level == DiagnosticStatus.ERROR and name.split(":")[0].rsplit("/", 1)[-1] == failure.node:
            values = {kv.key: kv.value for kv in st.values}
            if "msgs_kept" not in values:
                return st.message
            dropped = sum(int(v) for k, v in values.items() if k.startswith("dropped_"))
            return (f"{st.message.split('; ')[0]}: {values['msgs_kept']} messages kept, {dropped} dropped "
                    f"(bag {values.get('bag', '?')}, readable)")
    return ""
