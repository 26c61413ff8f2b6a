"""Small helpers the process-level and service-level tests share (imported as `helpers`: pytest puts tests/
on sys.path because the folder has no __init__.py)."""
from __future__ import annotations

import signal
import subprocess
import time


def spin_until(ex, cond, timeout: float = 10.0, step: float = 0.01) -> bool:
    """Spin executor `ex` until `cond()` holds or `timeout` seconds pass; returns `cond()`."""
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=step)
    return cond()


def stop_processes(procs: dict[str, subprocess.Popen], grace: float = 20.0) -> None:
    """SIGINT every process still running, then wait for each (killing one that outlives `grace`)."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            p.kill()


def wait_for_spinning(domain_id: int, roles: set[str], timeout: float) -> None:
    """Block until a node of each role (its /diagnostics hardware_id: "sim", "policy", "belief", ...) has published
    a status on `domain_id`: it is built (its checkpoint loaded) and spinning, not only on the graph."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from msgs_doc.ros import qos

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("spin_watch", context=ctx)
    seen: set[str] = set()
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: seen.update(s.hardware_id for s in m.status),
                             qos("/diagnostics"))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        assert spin_until(ex, lambda: roles <= seen, timeout, 0.1), f"spinning: {sorted(seen)}, wanted {sorted(roles)}"
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def write_history(path, series: dict, start=None, stockout: dict | None = None) -> str:
    """A raw history CSV as `cogol situations from-history` reads it (date, sku, quantity, and a stockout column
    where `stockout` is given): one row a day and SKU of `series` (SKU -> daily quantities), from `start`
    (default 2024-01-01). Returns the path as a string."""
    import datetime as dt

    start = start or dt.date(2024, 1, 1)
    with open(path, "w") as f:
        f.write("date,sku,quantity" + (",stockout" if stockout else "") + "\n")
        for i in range(len(next(iter(series.values())))):
            day = start + dt.timedelta(days=i)
            for sku, q in series.items():
                f.write(f"{day},{sku},{q[i]:g}" + (f",{int(stockout[sku][i])}" if stockout else "") + "\n")
    return str(path)


LOOKUP_LOGGER = """import json, os, sys


class _LogLookups:
    \"\"\"Logs each process that looks for one of the modules named in LOOKUP_MODULES (argv at the time), then lets
    the import go on.\"\"\"

    modules = set(os.environ["LOOKUP_MODULES"].split(","))

    def find_spec(self, name, path=None, target=None):
        if name in self.modules:
            with open(os.environ["LOOKUP_LOG"], "a") as f:
                f.write(json.dumps({"argv": sys.argv, "module": name}) + "\\n")
        return None


sys.meta_path.insert(0, _LogLookups())
"""


def lookup_logging_env(folder, modules) -> tuple[dict[str, str], object]:
    """(environment, log path): every Python process started with the environment logs each time it looks for one of
    `modules` (a sitecustomize on PYTHONPATH; the imports themselves go on)."""
    import os
    from pathlib import Path

    hook, log = Path(folder) / "hook", Path(folder) / "lookups.log"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(LOOKUP_LOGGER)
    env = {**os.environ, "LOOKUP_LOG": str(log), "LOOKUP_MODULES": ",".join(modules),
           "PYTHONPATH": os.pathsep.join(filter(None, [str(hook), os.environ.get("PYTHONPATH")]))}
    return env, log


def lookups_by_script(log) -> dict[str, set[str]]:
    """script name (argv[0]'s stem) -> the modules its process looked for, from a `lookup_logging_env` log."""
    import json
    from pathlib import Path

    looked: dict[str, set[str]] = {}
    for e in (json.loads(line) for line in (log.read_text().splitlines() if Path(log).exists() else [])):
        looked.setdefault(Path(e["argv"][0]).stem if e["argv"] else "", set()).add(e["module"])
    return looked


def run_protocol(script: str, protocol: dict, folder, timeout: float = 280, name: str = "p.json") -> dict:
    """Run lab script `script` (a path from the repository root) on `protocol`, written to folder/name (its runs go
    beside it), with --out folder/r.json; the result it wrote."""
    import json
    import sys
    from pathlib import Path

    path, out = Path(folder) / name, Path(folder) / "r.json"
    path.write_text(json.dumps(protocol))
    proc = subprocess.run([sys.executable, script, "--protocol", str(path), "--out", str(out)],
                          cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(out.read_text())


def refuses_an_uncommitted_copy(script: str, protocol, folder) -> str:
    """Run lab script `script` on a copy of committed protocol file `protocol` outside git; asserts it fails before
    writing a result, and returns its stderr (the refusal)."""
    import sys
    from pathlib import Path

    copy = Path(folder) / "protocol.json"
    copy.write_text(Path(protocol).read_text())
    proc = subprocess.run([sys.executable, script, "--protocol", str(copy)], cwd=Path(__file__).resolve().parents[1],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and not (Path(folder) / "result.json").exists(), proc.stderr[-2000:]
    return proc.stderr
