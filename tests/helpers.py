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
