"""A company's series through one stack (issue 34): a day of 10,000 series, the same policy in a per-series loop, a
two-year backtest, and the memory a series costs, measured in one run.

1. The fleet stack as processes (`cogol_bringup.stack.plan` of `cogol up AGENT --fleet generate:W,S,D`: the fleet
   sim and ONE fleet agent, no recorder) for `--days` days of `--series` series (W = `--warehouses`). A day is
   the sim's time from publishing the batch of states (`fleet_state`) to receiving the batch of orders
   (`fleet_action`): two DDS hops of the whole batch, the agent's decode, its one batched step of every series and
   its encode; `step_ms_10k` is its p50 over the days (the sim's end event, `step_ms`). The agent's own step p50 is
   its last /diagnostics status. Peak resident memory (VmHWM) of the sim and the agent, here and in a second run of
   `--baseline-series` series: `rss_mb_per_1k_series` = (peak at N - peak at the baseline) / (N - baseline) x 1000,
   both processes together (what a series adds, not the interpreters and libraries).
2. The same policy per series in a Python loop, in this process (on `--threads` torch threads, the agent node's 1): `--loop-series` one-stream copies of the agent
   (`with_streams(1)`) each stepped on its own series' state and situation for `--loop-days` days; its time per
   day scaled to N series (`loop_ms_per_day`), and `ratio_vs_loop` = that / `step_ms_10k`.
3. `backtest_s_10k_730`: the offline evaluation (`cogol_ros.inventory.fleet.fleet_replay`) of the agent on
   `generate_company` of `--backtest-series` series x `--backtest-days` days (default 10,000 x 730), in this process;
   the JSON names the size it ran (`backtest_series`, `backtest_days`) so a shorter run says so; one torch thread,
   as `cogol backtest` runs it.

    .venv/bin/python bench/bench_fleet.py [--series 10000] [--days 20] [--agent PATH] [--backtest-days 730]

The nodes run this working tree's code (PYTHONPATH). Node output goes to stderr; stdout holds a table and, last,
one JSON line. The machine is often shared: the load average is printed beside the numbers.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DEFAULT_AGENT = REPO / "cogol_ros" / "assets" / "lost_sales_scaled.safetensors"


def peak_rss_mb(pid: int) -> float | None:
    """A live process's peak resident set (VmHWM, MB), or None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def run_stack(agent: str, warehouses: int, skus: int, days: int, domain: int, timeout: float) -> dict:
    """The fleet stack as processes until the sim's end event: its step_ms, the agent's last status, peak RSS."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from cogol_bringup.stack import PARENT_ENV, StackConfig, plan
    from cogol_ros.deploy.contract import parse_episode_event
    from msgs_doc.ros import qos

    ns = f"/bench_fleet_{os.getpid()}_{skus}"
    cfg = StackConfig(agent, fleet=f"generate:{warehouses},{skus},{days},0", namespace=ns,
                      listeners={"episode": 1})
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(REPO), **{PARENT_ENV: str(os.getpid())})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_fleet", namespace=ns, context=ctx)
    end, status = {}, {}
    node.create_subscription(String, "episode", lambda m: end.update(e) if (e := parse_episode_event(m.data))["event"]
                             == "end" else None, qos("episode"))
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: status.update({s.hardware_id: {kv.key: kv.value for kv in s.values}
                                                      for s in m.status if s.name.startswith(ns)}),
                             qos("/diagnostics"))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    procs = {name: subprocess.Popen(argv, env=env, cwd=REPO, stdout=sys.stderr, stderr=sys.stderr)
             for name, argv in plan(cfg)}
    peaks = {name: 0.0 for name in procs}
    t0 = time.monotonic()
    try:
        while not end and time.monotonic() - t0 < timeout:
            ex.spin_once(timeout_sec=0.1)
            for name, p in procs.items():
                if p.poll() is not None and not end:
                    raise RuntimeError(f"{name} exited with {p.returncode} before the run's end")
                peaks[name] = max(peaks[name], peak_rss_mb(p.pid) or 0.0)
        if not end:
            raise RuntimeError(f"no end event within {timeout:.0f} s")
        stop = time.monotonic() + 1.5  # the agent's last status
        while time.monotonic() < stop:
            ex.spin_once(timeout_sec=0.1)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    agent_status = status.get("fleet_agent", {})
    return {"step_ms": end["step_ms"], "wall_s": time.monotonic() - t0, "peak_rss_mb": peaks,
            "agent_step_p50_ms": float(agent_status["latency_p50_ms"]) if "latency_p50_ms" in agent_status else None,
            "profit": end.get("return"), "days": end.get("steps")}


def loop_ms_per_day(agent_path: str, series: int, days: int, seed: int = 0) -> float:
    """Milliseconds a day takes for `series` series with the policy called once per series (a one-stream copy each),
    on the states and situations of a cold start with demand drawn per series."""
    from cogol_ros.inventory.fleet import first_situation, load_agent

    agent = load_agent(agent_path)
    copies = [agent.with_streams(1) for _ in range(series)]
    for a in copies:
        a.reset()
    width = int(agent.spec.state_dim)
    state = np.zeros((series, width))
    state[:, -3:] = (2, 0.6, 0.05)
    situation = first_situation(series)
    rng = np.random.default_rng(seed)
    times = []
    for _ in range(days):
        t0 = time.perf_counter()
        for j, a in enumerate(copies):
            a.step(state[j:j + 1], situation[j:j + 1])
        times.append(time.perf_counter() - t0)
        sales = rng.poisson(5.0, series).astype(float)
        situation = np.column_stack([sales, sales == 0, np.ones(series), np.zeros(series)])
    return float(np.median(times) * 1e3)


def backtest_s(agent_path: str, series: int, days: int, warehouses: int) -> float:
    from cogol_ros.data.company import generate_company
    from cogol_ros.inventory.fleet import fleet_replay
    from cogol_ros.inventory.history_replay import Economics

    company = generate_company(warehouses, max(series // warehouses, 1), days, seed=1)
    t0 = time.perf_counter()
    fleet_replay(agent_path, company, Economics())
    return time.perf_counter() - t0


def table(r: dict) -> str:
    rows = [("series x days through the stack", f"{r['series']} x {r['days']}"),
            ("step (state out -> orders in) p50 / p99", f"{r['step_ms_10k']:.1f} / {r['step_ms_p99']:.1f} ms"),
            ("agent's batched step p50", f"{r['agent_step_p50_ms']} ms"),
            (f"per-series loop, a day of {r['series']}", f"{r['loop_ms_per_day']:.0f} ms (timed on {r['loop_series']})"),
            ("ratio loop / stack step", f"{r['ratio_vs_loop']:.1f}x"),
            (f"backtest {r['backtest_series']} x {r['backtest_days']} days", f"{r['backtest_s_10k_730']:.1f} s"),
            ("peak RSS sim + agent", f"{r['rss_mb']:.0f} MB ({r['rss_mb_baseline']:.0f} MB at {r['baseline_series']})"),
            ("resident memory per 1,000 series", f"{r['rss_mb_per_1k_series']:.1f} MB"),
            ("load average", r["loadavg"])]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--series", type=int, default=10_000, help="series through the stack")
    ap.add_argument("--warehouses", type=int, default=10)
    ap.add_argument("--days", type=int, default=20, help="days through the stack")
    ap.add_argument("--agent", default=str(DEFAULT_AGENT), help="the lost-sales agent file every series runs")
    ap.add_argument("--baseline-series", type=int, default=100, help="series of the memory baseline run")
    ap.add_argument("--loop-series", type=int, default=1000, help="series the per-series loop is timed on")
    ap.add_argument("--loop-days", type=int, default=3)
    ap.add_argument("--backtest-series", type=int, default=10_000)
    ap.add_argument("--backtest-days", type=int, default=730, help="days of the backtest (730: two years)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch threads of the loop and the backtest in this process (the agent node's default: 1)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: random)")
    a = ap.parse_args(argv)
    if a.series % a.warehouses or a.baseline_series % a.warehouses or a.baseline_series >= a.series:
        raise SystemExit("--series and --baseline-series must be multiples of --warehouses, baseline < series")
    domain = a.domain if a.domain is not None else random.SystemRandom().randint(1, 101)
    import torch

    torch.set_num_threads(a.threads)  # the loop and the backtest on the agent node's threads (its `threads`: 1)
    timeout = 120 + 2.0 * a.days * max(a.series / 1000, 1)
    big = run_stack(a.agent, a.warehouses, a.series // a.warehouses, a.days, domain, timeout)
    base = run_stack(a.agent, a.warehouses, a.baseline_series // a.warehouses, a.days, domain, timeout)
    loop_n = min(a.loop_series, a.series)
    loop = loop_ms_per_day(a.agent, loop_n, a.loop_days) * a.series / loop_n
    bt = backtest_s(a.agent, a.backtest_series, a.backtest_days, a.warehouses)
    rss, rss0 = sum(big["peak_rss_mb"].values()), sum(base["peak_rss_mb"].values())
    r = {"agent": Path(a.agent).name, "series": a.series, "days": a.days, "warehouses": a.warehouses,
         "step_ms_10k": big["step_ms"]["p50"], "step_ms_p99": big["step_ms"]["p99"],
         "agent_step_p50_ms": big["agent_step_p50_ms"], "stack_wall_s": big["wall_s"],
         "loop_ms_per_day": loop, "loop_series": loop_n, "ratio_vs_loop": loop / big["step_ms"]["p50"],
         "backtest_s_10k_730": bt, "backtest_series": a.backtest_series, "backtest_days": a.backtest_days,
         "rss_mb": rss, "rss_mb_baseline": rss0, "baseline_series": a.baseline_series,
         "rss_mb_by_process": big["peak_rss_mb"],
         "threads": a.threads, "rss_mb_per_1k_series": (rss - rss0) / (a.series - a.baseline_series) * 1000,
         "loadavg": " ".join(f"{v:.2f}" for v in os.getloadavg())}
    print(table(r))
    print(json.dumps(r, allow_nan=False))
    return r


if __name__ == "__main__":
    main()
