"""Lockstep loop rate of the node stack beside a bare rclpy pair's round trip, measured in one run.

1. The bare pair (`bench/anchor_pair.py`, lockstep): two processes, a source stamping and publishing the sim's
   `state` JointState and an echo publishing each back as the `action`, with the contract's QoS of those topics,
   spun by the executor the nodes spin (`--executor`) and at their scheduling (`--rt-priority`), the next message
   sent from the echo's callback (as the sim steps from the action's). Half of `--pings` round trips run before
   the stack and half after (load drifts on a shared machine); p50/p99 over both, the pair's own period (send to
   send) and the source's CPU time per round trip: what one bare node pays to take one message and publish one.
   (Before issue 33 this was a 64-float Float64MultiArray ping-pong on the SingleThreadedExecutor whatever the
   nodes ran: on the EventsExecutor the bare round trip is shorter, so the same loop shows a higher ratio.)
2. The node stack, lockstep (sim + belief + policy as separate processes, `cogol_bringup.stack.up`, no
   recorder), for about `--steps` steps. The loop period is the difference of consecutive step stamps
   within an episode, read from the `reward` topic (the reward of step t carries the stamp the sim gave
   step t when it published s_t), so how late this process hears a reward does not enter it. Per-node
   latency p50/p99 is each node's last /diagnostics status (over its last 1000 messages):
     sim     step stamp (s_t published) -> its action received: the round trip through the agent
     belief  situation callback: message read, one encoder step, belief published
     policy  state received -> action published (includes the wait for c_t and b_t)
   and the CPU time of each node process per step (from /proc, over the steps heard).
3. A table, the ratio loop period / round trip (p50; the aim is at most 3: a step crosses three hops,
   sim -> belief -> policy -> sim, where a round trip crosses two, plus an encoder and an actor step), and
   one JSON line.

    .venv/bin/python bench/bench_loop.py [--steps 2000] [--pings 2000] [--checkpoint PATH] [--domain N]
                                         [--compose] [--executor events|single] [--backend torch|onnx|numpy]
                                         [--rt-priority N]

`--compose` runs belief and policy as one process (`policy_node agent`, `cogol up --compose`): the belief
reaches the policy without a DDS hop. `--executor` picks the nodes' executor (COGOL_EXECUTOR; default
events, rclpy's EventsExecutor), for the nodes and the bare pair alike; `--rt-priority N` runs the loop's nodes and
the pair at SCHED_FIFO N (`cogol up --rt-priority`).
`--backend onnx` (or numpy) exports the checkpoint (`cogol export`) into a temporary folder and runs the belief and
policy nodes on it on onnxruntime (or numpy alone, `backend:=numpy`); torch (default) runs the .safetensors, traced
(`Policy.load(traced=...)`).

Without --checkpoint the shipped cogol_ros/assets/tracking_cogol.safetensors is used, else a tiny one
is trained into a temporary folder. The nodes run this working tree's code (PYTHONPATH). Node output
goes to stderr; stdout holds the table and the JSON line. The machine is often shared: the load
average is printed beside the numbers.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import math
import os
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this working tree's packages (main() points the nodes' PYTHONPATH here too)

import rclpy  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402

from msgs_doc.ros import msg_type, qos  # noqa: E402
from node_runtime.messages import stamp_ns  # noqa: E402

ASSET = REPO / "cogol_ros" / "assets" / "tracking_cogol.safetensors"
WARMUP = 100
"""Round trips dropped at the start of each ping-pong run."""
MIN_CPU_STEPS = 100
"""Fewer steps between the first and last CPU sample give no CPU per step (the clock ticks at 10 ms)."""
NODES = {"sim": "step stamp -> its action received (round trip through the agent)",
         "belief": "situation callback: read, encoder step, publish",
         "policy": "state received -> action published (waits for c_t, b_t)",
         "agent": "belief + policy in one process (--compose): CPU only"}


# -- pure helpers ------------------------------------------------------------------------------------
def step_periods(stamps: dict[str, list[int]]) -> np.ndarray:
    """Seconds between consecutive step stamps (ns) of each episode, keyed by episode tag; the gap
    between two episodes is no step period."""
    out = [np.diff(np.sort(np.asarray(s, dtype=np.int64))) for s in stamps.values() if len(s) > 1]
    return np.concatenate(out) * 1e-9 if out else np.zeros(0)


def percentiles_ms(seconds) -> dict[str, float]:
    """p50/p99/mean of durations in seconds, in milliseconds."""
    ms = np.asarray(seconds, dtype=np.float64) * 1e3
    if ms.size == 0:
        raise ValueError("no samples to summarise")
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "mean_ms": float(ms.mean())}


def episodes_for(steps: int, episode_length: int) -> tuple[int, int]:
    """(episodes, steps per episode) covering about `steps` steps; fewer steps than one episode
    shorten the episode."""
    if steps < 2:
        raise ValueError(f"steps must be at least 2 (two stamps give one period), got {steps}")
    length = min(steps, episode_length)
    return round(steps / length), length


def main_thread_wakes(status: str) -> int:
    """The main thread's voluntary context switches from the text of /proc/<pid>/status (the thread group leader's
    own count): each time it slept and was woken, so per step the executor's wakes (one per message taken
    alone; fewer where several wait together)."""
    for line in status.splitlines():
        if line.startswith("voluntary_ctxt_switches:"):
            return int(line.split()[1])
    raise ValueError("no voluntary_ctxt_switches")


def proc_cpu_s(stat: str) -> float:
    """utime + stime of all threads, in seconds, from the text of /proc/<pid>/stat."""
    fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": fields 3.. ; utime is 14, stime 15
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def node_of(cmdline: str) -> str | None:
    """The stack node a /proc cmdline (NUL-separated) runs, e.g. `python -m policy_node.belief_node`."""
    args = cmdline.split("\0")
    for name, module in (("sim", "sim_node.sim_node"), ("belief", "policy_node.belief_node"),
                         ("policy", "policy_node.policy_node"), ("agent", "policy_node.agent")):
        if module in args:
            return name
    return None


def finite_or_none(x: float) -> float | None:
    """JSON has no NaN: a number that could not be measured is null."""
    return float(x) if x is not None and math.isfinite(x) else None


# -- the bare pair ------------------------------------------------------------------------------------
_spec = importlib.util.spec_from_file_location("anchor_pair", REPO / "bench" / "anchor_pair.py")
anchor_pair = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(anchor_pair)


def ping_pong(n: int, domain: int, ns: str, rt_priority: int = 0) -> tuple[np.ndarray, float, np.ndarray]:
    """(round-trip times in s, the source's CPU ms per round trip, its send-to-send periods in s) of n lockstep
    round trips of the bare pair (`anchor_pair`: the stack's QoS, executor and scheduling), warm-up dropped.
    One more ping than n is sent so that period i (send i to send i+1) pairs with round trip i: each period holds
    its round trip, so every percentile of the periods is at least the same percentile of the round trips."""
    r = anchor_pair.run_pair("lockstep", n + WARMUP + 1, domain, ns, rt_priority=rt_priority)
    sends = np.sort(np.asarray(list(r["states"]), dtype=np.int64))[WARMUP:WARMUP + n + 1]
    return np.asarray(r["rtt_s"][WARMUP:WARMUP + n]), r["cpu_ms_per_msg"], np.diff(sends) * 1e-9


# -- the node stack ------------------------------------------------------------------------------------
class Monitor:
    """Reward stamps per episode and the last /diagnostics status per node of namespace `ns`, heard on
    a context of its own and spun in a thread while `stack.up` runs in the main thread; it also samples
    the CPU time of each node process (and of this one) against the rewards heard, which tells
    per-message cost from waiting. The observer spins an EventsExecutor: it takes one message per
    step, and on a small machine its CPU competes with the loop it measures (on 2 cores: 0.25 instead
    of 0.58 ms per step with a SingleThreadedExecutor, and a loop period p50 about 15% lower)."""

    def __init__(self, domain: int, ns: str):
        self.ns = ns.rstrip("/")
        self.stamps: dict[str, list[int]] = {}
        self.status: dict[str, dict[str, str]] = {}
        self.heard = 0
        self.cpu_first: dict[str, tuple[int, float]] = {}
        self.cpu_last: dict[str, tuple[int, float]] = {}
        self.wakes_first: dict[str, tuple[int, int]] = {}
        self.wakes_last: dict[str, tuple[int, int]] = {}
        self._pids: dict[str, int] = {}
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_loop_monitor", namespace=self.ns, context=self.ctx)
        self.node.create_subscription(msg_type("reward"), "reward", self._on_reward, qos("reward"))
        self.node.create_subscription(msg_type("/diagnostics"), "/diagnostics", self._on_diagnostics,
                                      qos("/diagnostics"))
        self.executor = EventsExecutor(context=self.ctx)  # one-argument callbacks only (see shared/README)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _on_reward(self, msg):
        self.stamps.setdefault(msg.header.frame_id, []).append(stamp_ns(msg.header))
        self.heard += 1

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name.startswith(f"{self.ns}/"):
                self.status[st.hardware_id] = {kv.key: kv.value for kv in st.values}

    def _spin(self):
        next_sample = 0.0
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
            if self.heard and time.monotonic() >= next_sample:
                self._sample_cpu()
                next_sample = time.monotonic() + 0.1

    def _sample_cpu(self):
        """(rewards heard, CPU s) of each process at the first reward, then while rewards come in (the
        flush and shutdown after the last step are no loop cost). All nodes are up once the sim steps."""
        if not self._pids:
            self._pids = {"bench": os.getpid(), **self._children()}
        elif self.heard == self.cpu_last.get("bench", (-1, 0.0))[0]:
            return
        for name, pid in self._pids.items():
            try:
                cpu = proc_cpu_s(Path(f"/proc/{pid}/stat").read_text())
            except (OSError, IndexError, ValueError):
                continue  # exited
            self.cpu_first.setdefault(name, (self.heard, cpu))
            self.cpu_last[name] = (self.heard, cpu)
            try:
                wakes = main_thread_wakes(Path(f"/proc/{pid}/status").read_text())
            except (OSError, ValueError):
                continue
            self.wakes_first.setdefault(name, (self.heard, wakes))
            self.wakes_last[name] = (self.heard, wakes)

    @staticmethod
    def _children() -> dict[str, int]:
        """node name -> pid of this process's children that run a stack node."""
        out = {}
        for d in Path("/proc").glob("[0-9]*"):
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == os.getpid():
                    name = node_of((d / "cmdline").read_text())
                    if name:
                        out[name] = int(d.name)
            except (OSError, IndexError, ValueError):
                continue  # gone meanwhile
        return out

    def cpu_ms_per_step(self) -> dict[str, float]:
        """CPU ms per step heard between the first and the last sample of each process (NaN: too few)."""
        out = {}
        for name, (n0, c0) in self.cpu_first.items():
            n1, c1 = self.cpu_last[name]
            out[name] = (c1 - c0) * 1e3 / (n1 - n0) if n1 - n0 >= MIN_CPU_STEPS else math.nan
        return out

    def wakes_per_step(self) -> dict[str, float]:
        """Wakes of each process's main thread (the executor's) per step heard, as `cpu_ms_per_step`."""
        out = {}
        for name, (n0, w0) in self.wakes_first.items():
            n1, w1 = self.wakes_last[name]
            out[name] = (w1 - w0) / (n1 - n0) if n1 - n0 >= MIN_CPU_STEPS else math.nan
        return out

    def __enter__(self) -> "Monitor":
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@contextlib.contextmanager
def stdout_to_stderr():
    """Child processes inherit fd 1: point it at stderr while the stack runs, so stdout stays the report."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run_stack(checkpoint: str, steps: int, domain: int, ns: str, compose: bool = False, rt_priority: int = 0,
              realtime: bool = False, backend: str = "auto") -> dict:
    """Run the lockstep stack for about `steps` steps while a Monitor listens; the raw measurements.
    `checkpoint`: a .safetensors (torch nodes) or an export (onnxruntime or numpy nodes: `backend`)."""
    from cogol_bringup.stack import StackConfig, up
    from cogol_ros.learn.backends import read_meta, resolve

    meta = read_meta(checkpoint)
    episodes, length = episodes_for(steps, int(meta["episode_length"]))
    env_kwargs = dict(meta.get("env_kwargs", {}))
    if length != meta["episode_length"]:
        env_kwargs["episode_length"] = length
    cfg = StackConfig(checkpoint, env=meta["env"], episodes=episodes, mode="lockstep", namespace=ns,
                      domain_id=domain, env_kwargs=env_kwargs, listeners={"reward": 1}, compose=compose,
                      rt_priority=rt_priority, backend=backend, **({"realtime": True} if realtime else {}))
    with Monitor(domain, ns) as mon, stdout_to_stderr():
        t0 = time.monotonic()
        result = up(cfg, log=lambda s: print(s, file=sys.stderr), timeout=120 + 0.05 * episodes * length)
        wall = time.monotonic() - t0
        end = time.monotonic() + 3.0  # the last rewards and final statuses in flight
        while (mon.heard < episodes * length or not {"sim", "belief", "policy"} <= set(mon.status)) \
                and time.monotonic() < end:
            time.sleep(0.05)
    sim = mon.status.get("sim", {})
    return {"env": meta["env"], "episodes": episodes, "steps": episodes * length, "rewards_heard": mon.heard,
            "periods": step_periods(mon.stamps), "wall_s": wall, "returns": result["returns"],
            "status": mon.status, "cpu_ms_per_step": mon.cpu_ms_per_step(), "wakes_per_step": mon.wakes_per_step(),
            "realtime": realtime,
            "safe_actions": sum(int(e.get("safe_actions", 0)) for e in result["episodes"]),
            "timeouts": int(sim.get("timeouts", -1)), "backend": resolve(checkpoint, backend)}


def default_checkpoint(folder: Path) -> str:
    """The shipped tracking checkpoint, else a tiny one trained now (a few seconds)."""
    if ASSET.is_file():
        return str(ASSET)
    import torch

    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    torch.set_num_threads(1)
    cfg = TrainConfig(env="tracking", algo="cogol", total_steps=800, num_envs=2, learning_starts=200,
                      vae_pretrain_steps=20, vae_updates_per_episode=5, num_offline_per_z=4,
                      sac=SACConfig(hidden=(128, 128), batch_size=32))
    return str(Trainer(cfg, folder / "ckpt").run(progress=False, tensorboard=False))


# -- report --------------------------------------------------------------------------------------------
def summarise(pings: list[tuple[np.ndarray, float, np.ndarray]], stack: dict, checkpoint: str, domain: int,
              load: tuple[float, float], rt_priority: int = 0) -> dict:
    """Every number of the run, JSON-ready (null where a number could not be measured)."""
    rt = percentiles_ms(np.concatenate([r for r, _, _ in pings]))
    pair_period = percentiles_ms(np.concatenate([p for _, _, p in pings]))
    loop = percentiles_ms(stack["periods"])
    cpu = stack["cpu_ms_per_step"]
    wakes = stack.get("wakes_per_step", {})
    nodes = {k: {"latency_p50_ms": finite_or_none(float(v.get("latency_p50_ms", "nan"))),
                 "latency_p99_ms": finite_or_none(float(v.get("latency_p99_ms", "nan"))),
                 "cpu_ms_per_step": finite_or_none(cpu.get(k, math.nan)),
                 "wakes_per_step": finite_or_none(wakes.get(k, math.nan)),
                 **({"backend": v["backend"]} if "backend" in v else {})}  # what the node says it runs on
             for k, v in sorted(stack["status"].items(), key=lambda kv: list(NODES).index(kv[0]))
             if k in NODES}
    if "agent" in cpu:
        nodes["agent"] = {"latency_p50_ms": None, "latency_p99_ms": None,
                          "cpu_ms_per_step": finite_or_none(cpu["agent"]),
                          "wakes_per_step": finite_or_none(wakes.get("agent", math.nan))}
    return {"compose": "agent" in cpu, "executor": os.environ.get("COGOL_EXECUTOR", "events"),
            "backend": stack["backend"],
            "rt_priority": rt_priority, "realtime": bool(stack.get("realtime")),
            "pingpong": {"n": sum(len(r) for r, _, _ in pings), "rtt_p50_ms": rt["p50_ms"], "rtt_p99_ms": rt["p99_ms"],
                         "rtt_p50_before_ms": percentiles_ms(pings[0][0])["p50_ms"],
                         "rtt_p50_after_ms": percentiles_ms(pings[-1][0])["p50_ms"],
                         "period_p50_ms": pair_period["p50_ms"], "period_p99_ms": pair_period["p99_ms"],
                         "pinger_cpu_ms_per_rtt": float(np.mean([c for _, c, _ in pings])),
                         "what": "bare rclpy pair: the stack's QoS, executor and scheduling (bench/anchor_pair.py)"},
            "loop": {"env": stack["env"], "steps": stack["steps"], "episodes": stack["episodes"],
                     "rewards_heard": stack["rewards_heard"], "periods": len(stack["periods"]),
                     "period_p50_ms": loop["p50_ms"], "period_p99_ms": loop["p99_ms"],
                     "steps_per_s": 1e3 / loop["mean_ms"], "safe_actions": stack["safe_actions"],
                     "timeouts": stack["timeouts"], "wall_s": stack["wall_s"]},
            "nodes": nodes, "bench_cpu_ms_per_step": finite_or_none(cpu.get("bench", math.nan)),
            "ratio_period_to_rtt_p50": loop["p50_ms"] / rt["p50_ms"],
            "ratio_period_to_pair_period_p50": loop["p50_ms"] / pair_period["p50_ms"],
            "ratio_period_to_rtt_p99": loop["p99_ms"] / rt["p99_ms"], "checkpoint": checkpoint, "domain": domain,
            "cpus": os.cpu_count(), "load_avg_1min_before": round(load[0], 2), "load_avg_1min_after": round(load[1], 2)}


def table(r: dict) -> str:
    def f(x, width=8):
        return f"{x:{width}.3f}" if x is not None else f"{'-':>{width}s}"

    pp, lp = r["pingpong"], r["loop"]
    sched = f", SCHED_FIFO {r['rt_priority']}" if r.get("rt_priority") else ""
    lines = [f"{'':24s} {'p50 ms':>8s} {'p99 ms':>8s} {'CPU ms/step':>11s} {'wakes/step':>10s}",
             f"{'bare pair round trip':24s} {f(pp['rtt_p50_ms'])} {f(pp['rtt_p99_ms'])} "
             f"{f(pp['pinger_cpu_ms_per_rtt'], 11)} {'':10s}   {pp['n']} round trips, state/action JointState, the stack's QoS "
             f"and executor{sched}; p50 {pp['rtt_p50_before_ms']:.3f} before, {pp['rtt_p50_after_ms']:.3f} after "
             f"the stack; CPU: source",
             f"{'  its period':24s} {f(pp['period_p50_ms'])} {f(pp['period_p99_ms'])} {'':22s}   send to send (the pair's "
             f"own lockstep loop)",
             f"{'lockstep loop period':24s} {f(lp['period_p50_ms'])} {f(lp['period_p99_ms'])} {'':22s}   "
             f"{lp['steps_per_s']:.0f} steps/s, {lp['steps']} steps of {lp['env']} in {lp['episodes']} episode(s), "
             f"{lp['safe_actions']} safe actions"]
    lines += [f"{'  ' + k + ' latency':24s} {f(v['latency_p50_ms'])} {f(v['latency_p99_ms'])} "
              f"{f(v['cpu_ms_per_step'], 11)} {f(v.get('wakes_per_step'), 10)}   {NODES[k]}"
              for k, v in r["nodes"].items()]
    lines.append(f"{'  this process':24s} {'':8s} {'':8s} {f(r['bench_cpu_ms_per_step'], 11)}   "
                 "the monitor (reward, /diagnostics) and cogol up")
    ratio = r["ratio_period_to_rtt_p50"]
    how = f"nodes on the {r['executor']} executor and {r['backend']}" + (", belief and policy in one process"
                                                                        if r["compose"] else "") \
        + (", the real-time configuration (cogol up --realtime)" if r.get("realtime") else "")
    lines.append(f"loop period / round trip (p50): {ratio:.2f} ({'within' if ratio <= 3 else 'above'} the aim of 3; "
                 f"{how}); p99: {r['ratio_period_to_rtt_p99']:.2f}; against the pair's own period (p50): "
                 f"{r['ratio_period_to_pair_period_p50']:.2f}")
    busy = max(r["load_avg_1min_before"], r["load_avg_1min_after"]) > r["cpus"] - 0.5
    lines.append(f"load average {r['load_avg_1min_before']:.2f} -> {r['load_avg_1min_after']:.2f} on {r['cpus']} CPUs"
                 + (": other processes share the cores, the loop numbers are pessimistic" if busy else ""))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="lockstep steps of the node stack (about)")
    ap.add_argument("--pings", type=int, default=2000, help="ping-pong round trips (half before, half after)")
    ap.add_argument("--checkpoint", default=None, help="policy checkpoint (default: shipped or a tiny trained one)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID, 0-101 (default: random)")
    ap.add_argument("--compose", action="store_true", help="belief and policy nodes in one process")
    ap.add_argument("--executor", choices=("events", "single"), default=None,
                    help="the nodes' executor (default: COGOL_EXECUTOR, else events)")
    ap.add_argument("--backend", choices=("torch", "onnx", "numpy"), default="torch",
                    help="the belief and policy nodes' runtime (onnx, numpy: the checkpoint exported first)")
    ap.add_argument("--rt-priority", type=int, default=0, metavar="N",
                    help="SCHED_FIFO priority of the loop's nodes and of the bare pair (0: the default scheduler)")
    ap.add_argument("--realtime", action="store_true",
                    help="the stack as `cogol up EXPORT --realtime` runs it: --compose, an export (--backend onnx "
                         "unless numpy is given), SCHED_FIFO 20 "
                         "(or --rt-priority, also the pair's) and locked memory")
    ap.add_argument("--ns", default=f"/bench_loop_{os.getpid()}", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.realtime:
        from cogol_bringup.stack import REALTIME_PRIORITY

        a.compose, a.rt_priority = True, a.rt_priority or REALTIME_PRIORITY
        a.backend = "onnx" if a.backend == "torch" else a.backend  # an export's graphs
    paths = [str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    os.environ["PYTHONPATH"] = os.pathsep.join(paths)  # the nodes (and the pair) run this tree's code
    from node_runtime.process import fast_discovery

    fast_discovery()  # the monitor's participant too: the stack's Fast DDS profile, as cogol up's
    if a.executor:
        os.environ["COGOL_EXECUTOR"] = a.executor
    if not 0 <= a.rt_priority <= 99:
        ap.error(f"--rt-priority must be 0-99, got {a.rt_priority}")
    if a.pings < 2:
        ap.error(f"--pings must be at least 2, got {a.pings}")
    if a.steps < 2:
        ap.error(f"--steps must be at least 2, got {a.steps}")
    domain = a.domain if a.domain is not None else random.SystemRandom().randint(1, 101)
    if not 0 <= domain <= 101:
        ap.error(f"--domain must be 0-101, got {domain}")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        checkpoint = a.checkpoint or default_checkpoint(Path(tmp))
        if a.backend in ("onnx", "numpy"):
            from cogol_ros.deploy.onnx_export import export

            checkpoint = str(export(checkpoint, Path(tmp) / "export").paths["actor"].parent)
        pings = [ping_pong(a.pings // 2, domain, f"{a.ns}_pingpong", a.rt_priority)]
        stack = run_stack(checkpoint, a.steps, domain, a.ns, compose=a.compose, rt_priority=a.rt_priority,
                          realtime=a.realtime, backend=a.backend)
        pings.append(ping_pong(a.pings - a.pings // 2, domain, f"{a.ns}_pingpong", a.rt_priority))
    r = summarise(pings, stack, checkpoint, domain, (load0, os.getloadavg()[0]), a.rt_priority)
    print(table(r))
    print(json.dumps(r, allow_nan=False))


if __name__ == "__main__":
    main()
