"""The bare rclpy pair the stack's benchmarks measure against in the same run (bench_soak.py, bench_loop.py).

Two processes, as little as a control loop can be in rclpy: a *source* that stands for the sim (it reads the clock,
stamps a JointState of the sim's `state` and publishes it) and an *echo* that stands for the agent (it publishes
every message it takes straight back as the `action`). They use what the stack uses: the contract's QoS for `state`
and `action` (the publisher's profile, `subscriber_qos` for the subscriptions), the executor the nodes spin
(`node_runtime.process.default_executor`: EventsExecutor, or COGOL_EXECUTOR=single), the nodes' scheduling (the
SCHED_FIFO priority of COGOL_RT_PRIORITY, taken before `rclpy.init` as `node_runtime.process.realtime_scheduling` does
for the nodes, so the middleware's threads have it too) and one-argument callbacks. Two ways to pace it:

  realtime  the source publishes on a timer at `rate`, whatever comes back (the sim's real-time mode)
  lockstep  the source publishes the next message from the callback that took the echo of the last one (the sim's
            lockstep mode: one step per round trip)

The source measures: per message its stamp and the time the echo's callback read the clock, and its own CPU time
per message. What is left between this pair and the stack is the stack's own work: message conversions, the
belief and actor, the extra hops. `run_pair` starts both processes and returns what the source measured.

    .venv/bin/python bench/anchor_pair.py --mode realtime --rate 100 --count 1000 [--rt-priority 20]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MODES = ("realtime", "lockstep")
SETTLE_S = 0.5
"""Seconds the source waits after both directions have matched before it starts (discovery settles)."""
DRAIN_S = 0.5
"""Seconds the source still listens after its last message, for late echoes."""


def _prepare() -> None:
    """The nodes' scheduling, before rclpy.init (the middleware's threads inherit the priority)."""
    from node_runtime.process import realtime_scheduling

    realtime_scheduling()  # COGOL_RT_PRIORITY, set by run_pair as the launchers set it for the loop's nodes


def _echo_main(ns: str) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from msgs_doc.ros import msg_type, qos, subscriber_qos
    from node_runtime.process import default_executor

    rclpy.init()
    node = rclpy.create_node("anchor_echo", namespace=ns)
    pub = node.create_publisher(msg_type("action"), "action", qos("action"))
    node.create_subscription(msg_type("state"), "state", lambda m: pub.publish(m), subscriber_qos("state"))
    ex = default_executor()()
    ex.add_node(node)
    try:
        while True:  # (EventsExecutor's spin() took no message here; the nodes spin this way too)
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _source_main(ns: str, mode: str, rate: float, count: int) -> None:
    import rclpy
    from rclpy.task import Future

    from msgs_doc.ros import msg_type, qos, subscriber_qos
    from node_runtime.messages import header, stamp_ns
    from node_runtime.process import default_executor

    rclpy.init()
    node = rclpy.create_node("anchor_source", namespace=ns)
    pub = node.create_publisher(msg_type("state"), "state", qos("state"))
    msg = msg_type("state")(header=header(0, "anchor"), name=["robot"], position=[0.0], velocity=[0.0])
    sent: list[int] = []
    echoes: dict[int, int] = {}
    done, state = Future(), {"matched_at": None, "cpu0": 0.0, "wall0": 0.0, "timer": None}

    def send():
        t = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)  # refilled, as the sim does
        msg.position[0] = float(len(sent))
        sent.append(t)
        pub.publish(msg)

    def on_echo(m):
        t = time.time_ns()
        echoes.setdefault(stamp_ns(m.header), t)
        if mode == "lockstep" and len(sent) < count and stamp_ns(m.header) == sent[-1]:
            send()
        elif mode == "lockstep" and len(sent) >= count:
            finish()

    def finish():
        if not done.done():
            state["cpu"] = time.process_time() - state["cpu0"]
            state["wall"] = time.monotonic() - state["wall0"]
            done.set_result(True)

    def on_tick():
        if len(sent) >= count:
            node.destroy_timer(state["timer"])
            node.create_timer(DRAIN_S, finish)
            return
        send()

    def on_start():
        if pub.get_subscription_count() == 0 or sub.get_publisher_count() == 0:
            return
        now = time.monotonic()
        if state["matched_at"] is None:
            state["matched_at"] = now
        if now - state["matched_at"] < SETTLE_S:
            return
        node.destroy_timer(starter)
        state["cpu0"], state["wall0"] = time.process_time(), time.monotonic()
        if mode == "realtime":
            state["timer"] = node.create_timer(1.0 / rate, on_tick)
        else:
            send()
            node.create_timer(max(10.0, count * 0.05), finish)  # a lost message ends the run instead of hanging it

    sub = node.create_subscription(msg_type("action"), "action", on_echo, subscriber_qos("action"))
    starter = node.create_timer(0.02, on_start)
    ex = default_executor()()
    ex.add_node(node)
    try:
        while not done.done():
            ex.spin_once(timeout_sec=0.1)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print(json.dumps({"sent": sent, "echoes": [[s, echoes[s]] for s in sent if s in echoes],
                      "cpu_ms_per_msg": state["cpu"] * 1e3 / max(len(sent), 1), "wall_s": state["wall"]}), flush=True)


def run_pair(mode: str, count: int, domain: int, ns: str, rate: float = 0.0, rt_priority: int = 0,
             timeout: float | None = None) -> dict:
    """Run the pair for `count` messages (realtime: at `rate` Hz); returns {"states": {stamp: stamp}, "actions":
    {stamp: echo reception ns}} (the forms bench_soak.step_figures reads; a state's "reception" is its send), the
    round trips in seconds in send order, the source's CPU ms per message, the executor and the priority."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "realtime" and not rate > 0:
        raise ValueError("a realtime pair needs a rate > 0")
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain),
           "PYTHONPATH": os.pathsep.join([str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))])}
    if rt_priority:
        env["COGOL_RT_PRIORITY"] = str(rt_priority)
    else:
        env.pop("COGOL_RT_PRIORITY", None)
    base = [sys.executable, str(Path(__file__).resolve()), "--ns", ns]
    timeout = timeout or 60.0 + (count / rate if mode == "realtime" else count * 0.05)
    echo = subprocess.Popen(base + ["--role", "echo"], env=env, cwd=REPO, stdout=sys.stderr)
    try:
        src = subprocess.run(base + ["--role", "source", "--mode", mode, "--rate", str(rate), "--count", str(count)],
                             env=env, cwd=REPO, stdout=subprocess.PIPE, text=True, timeout=timeout)
    finally:
        echo.send_signal(signal.SIGINT)
        try:
            echo.wait(timeout=10)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
    if src.returncode != 0 or not src.stdout.strip():
        raise RuntimeError(f"the pair's source exited with code {src.returncode} and no result")
    out = json.loads(src.stdout.strip().splitlines()[-1])
    actions = {int(s): int(r) for s, r in out["echoes"]}
    return {"states": {int(s): int(s) for s in out["sent"]}, "actions": actions,
            "rtt_s": [(actions[s] - s) * 1e-9 for s in out["sent"] if s in actions],
            "cpu_ms_per_msg": float(out["cpu_ms_per_msg"]), "wall_s": float(out["wall_s"]),
            "executor": os.environ.get("COGOL_EXECUTOR", "events"), "rt_priority": int(rt_priority)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("source", "echo"), default=None, help="(internal) run one side")
    ap.add_argument("--mode", choices=MODES, default="realtime")
    ap.add_argument("--rate", type=float, default=100.0, help="realtime: messages per second")
    ap.add_argument("--count", type=int, default=1000, help="messages the source sends")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of both sides (0: none)")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    ap.add_argument("--ns", default=f"/anchor_{os.getpid()}")
    a = ap.parse_args()
    if a.role is not None:
        _prepare()
        return _echo_main(a.ns) if a.role == "echo" else _source_main(a.ns, a.mode, a.rate, a.count)
    r = run_pair(a.mode, a.count, a.domain, a.ns, a.rate, a.rt_priority)
    import numpy as np

    rtt = np.asarray(r["rtt_s"]) * 1e3
    print(json.dumps({"mode": a.mode, "sent": len(r["states"]), "echoed": len(r["actions"]),
                      "rtt_p50_ms": float(np.percentile(rtt, 50)), "rtt_p99_ms": float(np.percentile(rtt, 99)),
                      "cpu_ms_per_msg": r["cpu_ms_per_msg"], "executor": r["executor"], "rt_priority": a.rt_priority}))


if __name__ == "__main__":
    main()
