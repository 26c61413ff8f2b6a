"""Soak of the real-time loop: the tracking stack stepping at a fixed rate, for minutes, measured as a robot team
measures a controller: missed deadlines, action latency and each node's CPU share, as ratios to the period.

For each rate (`--rates`, Hz) and layout (`--layouts`: separate belief and policy processes, or `compose`d into
one) the stack runs in real-time mode (`cogol_bringup.stack.up`, mode realtime: the sim steps on its timer
with the newest fresh action) for `--seconds`, while a monitor process-side node listens to `state` and `action`
on the same QoS as the sim. Per step k (stamp t_k, the time the sim published s_k):
  latency     reception of the action for step k - t_k, from the middleware's reception timestamp of the
              monitor's sample (rmw MessageInfo.received_timestamp: not delayed by the monitor's own scheduling)
  late        latency > one period (the issue's missed deadline: the action came after the next tick was due)
  missing     a state whose action was never heard
  tick        t_{k+1} - t_k: how well the sim's timer holds the rate
and per node process the CPU share over the soak (user + system time of all its threads / wall time, from /proc):
the fraction of one core it uses, which is its CPU per step as a ratio to the period.
Aims (issue 21): at 100 Hz no missed deadline in 10 minutes and latency p99 below a quarter of the period.

The anchor (issue 33): before the runs of each rate, the bare rclpy pair of `bench/anchor_pair.py` runs in real-time
mode at that rate for `--anchor-seconds` (default `--seconds`) + the warm-up: a source publishing the sim's `state`
JointState on a timer at the rate, an echo publishing each back as the `action`, the contract's QoS, the nodes'
executor and the loop's scheduling (`--rt-priority`). Its figures are the same `step_figures` over (stamp, time the
source's callback took the echo), with the same aims; each run reports its latency and late/missing counts beside
the pair's, and the ratios stack / pair. Where the pair itself misses an aim, the machine (or rclpy) misses it
before the stack does: the run says so.

    .venv/bin/python bench/bench_soak.py [--seconds 600] [--rates 50,100] [--layouts separate,compose]
                                         [--checkpoint PATH] [--warmup 2] [--rt-priority N] [--anchor-seconds S]

The first `--warmup` seconds of each run are dropped (start-up). Node output goes to stderr; stdout holds a
table per run and one JSON line at the end. The machine is often shared: the load average is printed per run.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import importlib.util  # noqa: E402

_spec = importlib.util.spec_from_file_location("bench_loop", REPO / "bench" / "bench_loop.py")
bench_loop = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_loop)
anchor_pair = bench_loop.anchor_pair  # the bare rclpy pair (bench/anchor_pair.py)

import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from msgs_doc.ros import msg_type, qos, subscriber_qos  # noqa: E402

LAYOUTS = ("separate", "compose")


# -- pure helpers ------------------------------------------------------------------------------------
def step_figures(states: dict[int, int], actions: dict[int, int], period_s: float, warmup_ns: int = 0) -> dict:
    """Latency, late and missing actions and tick spacing from {step stamp: reception ns} of states and actions
    (the first `warmup_ns` after the first stamp dropped), all durations also as ratios to the period."""
    if not states:
        raise ValueError("no state heard: the stack did not step")
    first = min(states)
    stamps = np.array(sorted(s for s in states if s - first >= warmup_ns), dtype=np.int64)
    if len(stamps) < 2:
        raise ValueError(f"{len(stamps)} steps after the warm-up: run longer than the warm-up")
    lat = np.array([actions[s] - s for s in stamps if s in actions], dtype=np.float64) * 1e-9
    ticks = np.diff(stamps) * 1e-9
    ticks = ticks[ticks < 10 * period_s]  # the gap between two episodes is no tick
    period_ms = period_s * 1e3
    out = {"steps": int(len(stamps)), "actions": int(len(lat)), "missing": int(len(stamps) - len(lat)),
           "late": int((lat > period_s).sum()), "period_ms": period_ms}
    for name, v in (("latency", lat), ("tick", ticks)):
        if len(v) == 0:
            out[name] = None
            continue
        p50, p99, mx = (float(x) * 1e3 for x in (np.percentile(v, 50), np.percentile(v, 99), v.max()))
        out[name] = {"p50_ms": p50, "p99_ms": p99, "max_ms": mx, "p50_ratio": p50 / period_ms,
                     "p99_ratio": p99 / period_ms, "max_ratio": mx / period_ms}
    out["missed_deadlines"] = out["late"] + out["missing"]
    return out


def cdr_stamp_ns(raw: bytes) -> int:
    """header.stamp in ns of a serialised message whose first field is a std_msgs/Header (JointState): after
    the 4-byte CDR encapsulation, stamp.sec (int32) and stamp.nanosec (uint32), little-endian (the
    encapsulation's byte order flag, checked)."""
    if len(raw) < 12 or raw[1] not in (0, 1):
        raise ValueError(f"not a CDR message with a header ({len(raw)} bytes)")
    sec, nanosec = struct.unpack_from("<iI" if raw[1] == 1 else ">iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


STAGES = (("situation", "the sim wrote c_t (after s_t)"), ("belief", "the belief node wrote b_t"),
          ("action", "the policy wrote a_t"))


def stage_figures(written: dict[str, dict[int, int]], warmup_ns: int = 0) -> dict[str, dict[str, float]]:
    """Where a step's time goes: per stage, p50/p99 ms of (source stamp of that topic's message of step k) - (the
    previous stage's; the first: the step stamp, the time the sim read its clock for s_k), over the steps every
    topic has. A belief written after the action (a composed agent acts first) gives a negative stage."""
    keys = set.intersection(*(set(written.get(t, {})) for t, _ in STAGES)) if written else set()
    first = min(keys, default=0)
    keys = sorted(k for k in keys if k - first >= warmup_ns)
    if not keys:
        return {}
    out, prev = {}, np.array(keys, dtype=np.int64)  # ns as integers: a float64 of an epoch in ns has 128 ns steps
    for topic, what in STAGES:
        at = np.array([written[topic][k] for k in keys], dtype=np.int64)
        d = (at - prev) * 1e-6
        out[what] = {"p50_ms": float(np.percentile(d, 50)), "p99_ms": float(np.percentile(d, 99))}
        prev = at
    total = (np.array([written["action"][k] for k in keys], dtype=np.int64) - np.array(keys, dtype=np.int64)) * 1e-6
    out["step stamp to the action written"] = {"p50_ms": float(np.percentile(total, 50)),
                                               "p99_ms": float(np.percentile(total, 99))}
    return out


def verdict(fig: dict) -> dict[str, bool]:
    """The issue's aims for one run: no missed deadline, latency p99 < period / 4."""
    lat = fig["latency"]
    return {"no_missed_deadline": fig["missed_deadlines"] == 0,
            "p99_below_quarter_period": lat is not None and lat["p99_ratio"] < 0.25}


# -- the monitor ---------------------------------------------------------------------------------------
class SoakMonitor:
    """Reception times of `state` and `action` per step stamp, and CPU samples of the stack's processes, on a
    context of its own, spun in a thread (SingleThreadedExecutor: its callbacks take the message info)."""

    def __init__(self, domain: int, ns: str, rt_priority: int = 0, stages: bool = False):
        """`rt_priority`: the loop's SCHED_FIFO priority; the monitor's middleware threads, created by its init here,
        then run one below it, so that the reception stamps are not delayed behind ordinary tasks (the loop
        itself still preempts the monitor). `stages`: also hear `situation` and `belief` and keep every sample's
        source (publish) stamp, for `stage_figures`."""
        self.ns = ns.rstrip("/")
        if rt_priority > 1:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority - 1))
        self._rt = rt_priority > 1
        self.states: dict[int, int] = {}
        self.actions: dict[int, int] = {}
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_soak_monitor", namespace=self.ns, context=self.ctx)
        for topic, store in (("state", self.states), ("action", self.actions)):  # raw: no message built per step
            self.node.create_subscription(msg_type(topic), topic, self._recorder(store), subscriber_qos(topic),
                                          raw=True)
        self.written: dict[str, dict[int, int]] = {}
        """topic -> {step stamp: the publisher's source timestamp} (with `stages`)."""
        for topic in ("state", "situation", "belief", "action") if stages else ():
            self.written[topic] = {}
            self.node.create_subscription(msg_type(topic), topic, self._recorder(self.written[topic], "source"),
                                          subscriber_qos(topic), raw=True)
        self.sim_status: dict[str, str] = {}
        """The sim's last /diagnostics values (its own count of missed deadlines: ticks without their action)."""
        self.node.create_subscription(msg_type("/diagnostics"), "/diagnostics", self._on_diagnostics,
                                      qos("/diagnostics"))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.cpu: dict[str, list[tuple[float, float]]] = {}
        self._pids: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)

    @staticmethod
    def _recorder(store: dict[int, int], stamp: str = "received"):
        """A raw callback keeping, per step stamp, the sample's `stamp` timestamp: "received" (the middleware's
        reception here) or "source" (the publisher's write)."""
        key = f"{stamp}_timestamp"

        def on_msg(raw: bytes, info):
            store.setdefault(cdr_stamp_ns(raw), int(info[key]))
        return on_msg

    def _on_diagnostics(self, msg):
        for st in msg.status:
            if st.name.startswith(f"{self.ns}/") and st.hardware_id == "sim":
                self.sim_status = {kv.key: kv.value for kv in st.values}

    def _spin(self):
        next_sample = 0.0
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)
            if self.states and time.monotonic() >= next_sample:
                self._sample_cpu()
                next_sample = time.monotonic() + 1.0

    def _sample_cpu(self):
        if not self._pids:
            self._pids = {"bench": os.getpid(), **bench_loop.Monitor._children()}
        now = time.monotonic()
        for name, pid in self._pids.items():
            try:
                cpu = bench_loop.proc_cpu_s(Path(f"/proc/{pid}/stat").read_text())
            except (OSError, IndexError, ValueError):
                continue
            self.cpu.setdefault(name, []).append((now, cpu))

    def cpu_share(self, warmup_s: float) -> dict[str, float | None]:
        """Per process: CPU seconds / wall seconds between its first sample after the warm-up and its last."""
        out = {}
        for name, samples in self.cpu.items():
            t_first = samples[0][0] + warmup_s
            kept = [s for s in samples if s[0] >= t_first]
            if len(kept) < 2 or kept[-1][0] - kept[0][0] < 1.0:
                out[name] = None
                continue
            out[name] = (kept[-1][1] - kept[0][1]) / (kept[-1][0] - kept[0][0])
        return out

    def __enter__(self) -> "SoakMonitor":
        self._thread.start()
        if self._rt:  # the middleware's threads and the spin thread are started: the rest of the bench as before
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


# -- one soak --------------------------------------------------------------------------------------------
def soak(checkpoint: str, rate: float, layout: str, seconds: float, warmup: float, domain: int, ns: str,
         rt_priority: int = 0, stages: bool = False, realtime: bool = False) -> dict:
    """Run the real-time stack at `rate` Hz for about `seconds` (+ warm-up); its figures."""
    from cogol_bringup.stack import StackConfig, up
    from cogol_ros.learn.backends import read_meta

    meta = read_meta(checkpoint)
    length = int(meta["episode_length"])
    episodes = max(1, math.ceil((seconds + warmup) * rate / length))
    cfg = StackConfig(checkpoint, env=meta["env"], episodes=episodes, mode="realtime", rate=float(rate),
                      namespace=ns, domain_id=domain, env_kwargs=dict(meta.get("env_kwargs", {})),
                      listeners={"state": 1, "action": 1}, compose=layout == "compose", rt_priority=rt_priority,
                      realtime=realtime)
    if stages:  # the monitor hears these too: their publishers wait for it (the belief where there is one)
        heard = {"situation": 1, **({"belief": 1} if cfg.uses_belief else {})}
        cfg = dataclasses.replace(cfg, listeners={**cfg.listeners, **heard})
    load0 = os.getloadavg()
    with SoakMonitor(domain, ns, rt_priority, stages) as mon, bench_loop.stdout_to_stderr():
        t0 = time.monotonic()
        result = up(cfg, log=lambda s: print(s, file=sys.stderr), timeout=120 + 2 * episodes * length / rate)
        wall = time.monotonic() - t0
        end = time.monotonic() + 3.0  # the last actions and the sim's final diagnostics in flight
        while time.monotonic() < end and int(mon.sim_status.get("steps", -1)) < episodes * length:
            time.sleep(0.05)
    fig = step_figures(mon.states, mon.actions, 1.0 / rate, int(warmup * 1e9))
    share = mon.cpu_share(warmup)
    sim_missed = mon.sim_status.get("missed_deadlines")
    fig.update({"rate_hz": rate, "layout": layout, "rt_priority": cfg.rt_priority, "realtime": cfg.realtime,
                "episodes": episodes, "wall_s": wall,
                "sim_missed_deadlines": int(sim_missed) if sim_missed is not None else None,
                # the sim's own view: an action's stamp to the end of its callback, its last 1000 steps (/diagnostics)
                "sim_latency_last_1000": {k: float(mon.sim_status[f"latency_{k}_ms"]) for k in ("p50", "p99")
                                          if f"latency_{k}_ms" in mon.sim_status},
                "safe_actions": sum(int(e.get("safe_actions", 0)) for e in result["episodes"]),
                "safe_actions_by": {k: sum(int(e.get("safe_actions_by", {}).get(k, 0)) for e in result["episodes"])
                                    for k in ("sim", "policy")},
                "cpu_share": {k: bench_loop.finite_or_none(v) if v is not None else None for k, v in share.items()},
                "load_avg": [round(load0[0], 2), round(os.getloadavg()[0], 2)], "checkpoint": checkpoint})
    if stages:
        fig["stages"] = stage_figures(mon.written, int(warmup * 1e9))
    fig["aims"] = verdict(fig)
    return fig


def anchor(rate: float, seconds: float, warmup: float, domain: int, ns: str, rt_priority: int = 0) -> dict:
    """The bare pair in real-time mode at `rate` for `seconds` (+ warm-up): its `step_figures` and aims."""
    load0 = os.getloadavg()
    pair = anchor_pair.run_pair("realtime", max(2, math.ceil((seconds + warmup) * rate)), domain, ns, rate=rate,
                                rt_priority=rt_priority)
    fig = step_figures(pair["states"], pair["actions"], 1.0 / rate, int(warmup * 1e9))
    fig.update({"rate_hz": rate, "rt_priority": rt_priority, "executor": pair["executor"],
                "source_cpu_ms_per_msg": pair["cpu_ms_per_msg"], "wall_s": pair["wall_s"],
                "load_avg": [round(load0[0], 2), round(os.getloadavg()[0], 2)]})
    fig["aims"] = verdict(fig)
    return fig


def versus(f: dict, pair: dict) -> dict:
    """The stack run `f` against the pair at its rate: latency ratios stack / pair, and both counts of misses."""
    out: dict = {}
    for k in ("p50_ms", "p99_ms", "max_ms"):
        s, a = (f["latency"] or {}).get(k), (pair["latency"] or {}).get(k)
        out[f"latency_{k[:-3]}_ratio"] = s / a if s is not None and a else None
    s, a = (f["tick"] or {}).get("p99_ms"), (pair["tick"] or {}).get("p99_ms")
    out["tick_p99_ratio"] = s / a if s is not None and a else None
    for k in ("late", "missing"):
        out[k] = {"stack": f[k], "pair": pair[k]}
    out["pair_misses"] = [name for name, ok in pair["aims"].items() if not ok]
    return out


def anchor_table(a: dict) -> str:
    lat, tick = a["latency"], a["tick"]

    def r(d, k):
        return f"{d[k]:.3f}" if d else "-"
    sched = f", SCHED_FIFO {a['rt_priority']}" if a["rt_priority"] else ""
    misses = [name for name, ok in a["aims"].items() if not ok]
    return "\n".join([
        f"{a['rate_hz']:g} Hz bare pair (anchor_pair.py: the stack's QoS, {a['executor']} executor{sched}): {a['steps']} "
        f"messages in {a['wall_s']:.0f} s, load {a['load_avg'][0]:.2f} -> {a['load_avg'][1]:.2f}",
        f"  late {a['late']}, missing {a['missing']}; latency / period: p50 {r(lat, 'p50_ratio')}, p99 "
        f"{r(lat, 'p99_ratio')}, max {r(lat, 'max_ratio')} (p50 {r(lat, 'p50_ms')} ms, p99 {r(lat, 'p99_ms')} ms); "
        f"tick / period p99 {r(tick, 'p99_ratio')}, max {r(tick, 'max_ratio')}; source CPU "
        f"{a['source_cpu_ms_per_msg']:.3f} ms per message",
        "  the pair meets the aims" if not misses else f"  THE PAIR ITSELF MISSES: {', '.join(misses)}"])


def table(f: dict) -> str:
    def r(d, k):
        return f"{d[k]:.3f}" if d else "-"

    lat, tick = f["latency"], f["tick"]
    cpu = ", ".join(f"{k} {v:.3f}" for k, v in f["cpu_share"].items() if v is not None)
    return "\n".join([
        f"{f['rate_hz']:g} Hz {f['layout']}{' SCHED_FIFO ' + str(f['rt_priority']) if f['rt_priority'] else ''}"
        f"{' (cogol up --realtime)' if f.get('realtime') else ''}: {f['steps']} steps in {f['wall_s']:.0f} s, load {f['load_avg'][0]:.2f} -> "
        f"{f['load_avg'][1]:.2f} on {os.cpu_count()} CPUs",
        f"  missed deadlines {f['missed_deadlines']} (late {f['late']}, missing {f['missing']}; the sim counted "
        f"{f['sim_missed_deadlines']} ticks without their step's action, over the whole run; its own latency over "
        f"its last 1000 steps: {', '.join(f'{k} {v:.2f} ms' for k, v in f['sim_latency_last_1000'].items()) or '-'}); "
        f"safe actions "
        f"{f['safe_actions']} {f['safe_actions_by']}",
        f"  action latency / period: p50 {r(lat, 'p50_ratio')}, p99 {r(lat, 'p99_ratio')}, max {r(lat, 'max_ratio')} "
        f"(p50 {r(lat, 'p50_ms')} ms, p99 {r(lat, 'p99_ms')} ms, max {r(lat, 'max_ms')} ms; period {f['period_ms']:g} ms)",
        f"  tick / period: p50 {r(tick, 'p50_ratio')}, p99 {r(tick, 'p99_ratio')}, max {r(tick, 'max_ratio')}",
        f"  CPU share of one core (= CPU per step / period): {cpu}",
        f"  aims: no missed deadline {'yes' if f['aims']['no_missed_deadline'] else 'NO'}, p99 < period/4 "
        f"{'yes' if f['aims']['p99_below_quarter_period'] else 'NO'}",
        *(f"  stage {name}: p50 {v['p50_ms']:.2f} ms, p99 {v['p99_ms']:.2f} ms" for name, v in f.get("stages", {}).items()),
        *([] if "vs_anchor" not in f else [_versus_line(f["vs_anchor"])])])


def _versus_line(v: dict) -> str:
    def x(k):
        return f"{v[k]:.2f}x" if v[k] is not None else "-"
    return (f"  against the bare pair: latency p50 {x('latency_p50_ratio')}, p99 {x('latency_p99_ratio')}, max "
            f"{x('latency_max_ratio')}, tick p99 {x('tick_p99_ratio')}; late {v['late']['stack']} (pair "
            f"{v['late']['pair']}), missing {v['missing']['stack']} (pair {v['missing']['pair']})"
            + (f"; the pair itself misses {', '.join(v['pair_misses'])}" if v["pair_misses"] else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="soak length per run (after the warm-up)")
    ap.add_argument("--rates", default="50,100", help="comma separated step rates in Hz")
    ap.add_argument("--layouts", default="separate,compose", help=f"comma separated, of {', '.join(LAYOUTS)}")
    ap.add_argument("--checkpoint", default=str(bench_loop.ASSET), help="policy checkpoint or export")
    ap.add_argument("--warmup", type=float, default=2.0, help="seconds dropped at the start of each run")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="SCHED_FIFO priority of the loop's nodes (StackConfig.rt_priority; 0: default scheduler)")
    ap.add_argument("--stages", action="store_true",
                    help="also time each stage of a step (sim, belief, policy) from the publishers' source stamps; "
                         "the monitor then hears situation and belief too, which costs their publishers a reader")
    ap.add_argument("--anchor-seconds", type=float, default=None,
                    help="length of the bare pair's run per rate (default: --seconds)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID, 0-101 (default: random)")
    ap.add_argument("--realtime", action="store_true",
                    help="the stack as `cogol up EXPORT --realtime` runs it: the composed agent on the export (the "
                         "checkpoint exported first where it is none), SCHED_FIFO 20 (or --rt-priority, also the "
                         "pair's) and locked memory; --layouts is compose")
    a = ap.parse_args()
    if a.realtime:
        from cogol_bringup.stack import REALTIME_PRIORITY

        a.layouts, a.rt_priority = "compose", a.rt_priority or REALTIME_PRIORITY
    try:
        rates = [float(x) for x in a.rates.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--rates {a.rates!r}: expected numbers like 50,100")
    layouts = [x.strip() for x in a.layouts.split(",") if x.strip()]
    if not rates or any(not 0 < x <= 1000 for x in rates):
        ap.error("--rates: each in (0, 1000] Hz")
    if not layouts or set(layouts) - set(LAYOUTS):
        ap.error(f"--layouts: of {', '.join(LAYOUTS)}")
    if a.seconds <= 1 or a.warmup < 0:
        ap.error("--seconds must be > 1 and --warmup >= 0")
    anchor_s = a.seconds if a.anchor_seconds is None else a.anchor_seconds
    if anchor_s <= 1:
        ap.error("--anchor-seconds must be > 1")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(
        os.pathsep))])  # the nodes run this working tree's code
    from node_runtime.process import fast_discovery

    fast_discovery()  # the monitor's participant too: the stack's Fast DDS profile, as cogol up's
    domain = a.domain if a.domain is not None else random.SystemRandom().randint(1, 101)
    runs, anchors = [], []
    tmp = tempfile.TemporaryDirectory(prefix="bench-soak-")
    from cogol_ros.learn.onnx_policy import is_export

    if a.realtime and not is_export(a.checkpoint):
        from cogol_ros.deploy.onnx_export import export

        a.checkpoint = str(export(a.checkpoint, Path(tmp.name) / "export").paths["actor"].parent)
    for rate in rates:
        pair = anchor(rate, anchor_s, a.warmup, domain, f"/bench_soak_{os.getpid()}_{int(rate)}_pair", a.rt_priority)
        print(anchor_table(pair), flush=True)
        anchors.append(pair)
        for layout in layouts:
            f = soak(a.checkpoint, rate, layout, a.seconds, a.warmup, domain,
                     f"/bench_soak_{os.getpid()}_{int(rate)}_{layout}", a.rt_priority, a.stages, a.realtime)
            f["vs_anchor"] = versus(f, pair)
            print(table(f), flush=True)
            runs.append(f)
    tmp.cleanup()
    print(json.dumps({"runs": runs, "anchors": anchors, "domain": domain, "cpus": os.cpu_count()}, allow_nan=False))


if __name__ == "__main__":
    main()
