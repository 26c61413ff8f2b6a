"""Soak of the nodes' clean stop (tests/test_e2e_stack.py::test_nodes_exit_cleanly_on_signals, run many times): the
belief, policy, sim and feed nodes as processes on a domain of their own, each waiting for its partners; once all
four spin (each published its status on /diagnostics), SIGINT or SIGTERM (alternating) to every one. A run passes when each exits by itself
within 30 s with code 0, no traceback and no forced stop; a node still running then is asked for its threads'
stacks (SIGUSR1), killed, and its stderr kept under --out. Prints each failure and the count of passes.

    nice -n 10 .venv/bin/python bench/soak_signals.py --runs 200 --out out/soak_signals [--parallel 2]
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT = str(REPO / "cogol_ros" / "assets" / "tracking_cogol.safetensors")


def spinning(domain: int, timeout: float) -> bool:
    """Whether all four nodes published a /diagnostics status (built, checkpoint loaded, spinning) in time."""
    sys.path.insert(0, str(REPO / "tests"))
    from helpers import wait_for_spinning

    try:
        wait_for_spinning(domain, {"belief", "policy", "sim", "situation_feed"}, timeout)
        return True
    except AssertionError:
        return False


def one_run(k: int, domain: int, out: Path) -> str | None:
    """None when every node stopped cleanly, else what went wrong."""
    from cogol_bringup.stack import executable

    sig = (signal.SIGINT, signal.SIGTERM)[k % 2]
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cmds = {"belief_node": executable("policy_node", "belief_node") + ["--ros-args", "-p", f"agent:={CHECKPOINT}"],
            "policy_node": executable("policy_node", "policy_node") + ["--ros-args", "-p", f"agent:={CHECKPOINT}"],
            "sim_node": executable("sim_node", "sim_node"), "situation_feed": executable("sim_node", "situation_feed")}
    logs = {n: tempfile.TemporaryFile(mode="w+") for n in cmds}
    procs = {n: subprocess.Popen(c, env=env, cwd=REPO, stderr=logs[n]) for n, c in cmds.items()}
    problems = []
    try:
        if not spinning(domain, 180):
            return f"run {k}: the nodes did not come up"
        time.sleep(1.0)
        for p in procs.values():
            p.send_signal(sig)
        for name, p in procs.items():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGUSR1)
                time.sleep(1.0)
                p.kill()
                p.wait()
                problems.append(f"{name} still ran 30 s after {sig.name}")
                continue
            logs[name].seek(0)
            err = logs[name].read()
            if p.returncode != 0 or "Traceback" in err or "did not finish within" in err:
                problems.append(f"{name} exited {p.returncode} after {sig.name}"
                                + (" (forced by its watchdog)" if "did not finish within" in err else "")
                                + (" with a traceback" if "Traceback" in err else ""))
        if problems:
            for name, f in logs.items():
                f.seek(0)
                (out / f"run{k}_{name}.log").write_text(f.read())
            return f"run {k}: " + "; ".join(problems)
        return None
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--parallel", type=int, default=1)
    ap.add_argument("--out", default="out/soak_signals")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with ThreadPoolExecutor(a.parallel) as pool:
        results = list(pool.map(lambda k: one_run(k, 210 + (k % a.parallel) * 10 + (k // a.parallel) % 10, out),
                                range(a.runs)))
    failures = [r for r in results if r]
    for f in failures:
        print(f)
    print(f"{a.runs - len(failures)} of {a.runs} runs stopped cleanly ({time.monotonic() - t0:.0f} s, load "
          f"{os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
