"""What a pause costs the next step: the same small pieces of a node's step run back to back, then each after an
idle gap of 1 and 10 ms (a control loop at 1 kHz and 100 Hz sleeps that long between steps), as ratios to
back to back. On a VM whose vCPU is shared or halts when idle, code that ran in 20 us warm takes several times
that after a pause: the real-time soak's CPU per step is above the lockstep loop's for this reason
(docs/benchmarks.md). Also a round trip over two pipes between two processes (the kernel's wake-up, no DDS).

    .venv/bin/python bench/bench_idle.py [--repeats 300] [--busy]

`--busy` spends each gap busy-waiting instead of sleeping: a slowdown that stays then comes from what the gap
evicts (caches on a shared host), not from waking up.

Pieces: serialising a JointState (rclpy's C conversion, the first part of a publish), building one, and a 64x64
float32 matrix product (numpy, about an inference's size). Prints one line per piece and a JSON line at the end.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

GAPS_S = (0.0, 0.001, 0.010)


def busy_wait(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def timed_after_gaps(fn, repeats: int, gaps=GAPS_S, wait=time.sleep) -> dict[str, float]:
    """Median seconds of `fn()` run `repeats` times after each idle gap (0: back to back), spent in `wait`."""
    fn()  # first-call costs (imports, type support) out of the way
    out = {}
    for gap in gaps:
        ts = []
        for _ in range(repeats):
            if gap:
                wait(gap)
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        out[f"{gap * 1e3:g}ms"] = float(np.median(ts))
    return out


def pipe_round_trip(repeats: int, gaps=GAPS_S, wait=time.sleep) -> dict[str, float]:
    """Median round trip (s) of one byte to a child process and back, after each idle gap."""
    r1, w1 = os.pipe()
    r2, w2 = os.pipe()
    pid = os.fork()
    if pid == 0:  # the echo
        while True:
            b = os.read(r1, 1)
            if b in (b"q", b""):
                os._exit(0)
            os.write(w2, b)

    def once():
        os.write(w1, b"x")
        os.read(r2, 1)

    try:
        return timed_after_gaps(once, repeats, gaps, wait)
    finally:
        os.write(w1, b"q")
        os.waitpid(pid, 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=300, help="runs per piece and gap")
    ap.add_argument("--busy", action="store_true", help="busy-wait the gaps instead of sleeping")
    a = ap.parse_args()
    if a.repeats < 10:
        ap.error("--repeats must be >= 10")
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    msg = JointState(name=["target_cos", "target_sin"], position=[0.6, 0.8])
    x = np.random.default_rng(0).random((64, 64), dtype=np.float32)
    pieces = {"serialize JointState": lambda: serialize_message(msg),
              "build JointState": lambda: JointState(name=["target_cos", "target_sin"], position=[0.6, 0.8]),
              "64x64 matmul": lambda: x @ x}
    wait = busy_wait if a.busy else time.sleep
    results = {name: timed_after_gaps(fn, a.repeats, wait=wait) for name, fn in pieces.items()}
    results["pipe round trip"] = pipe_round_trip(a.repeats, wait=wait)
    for name, r in results.items():
        base = r["0ms"]
        print(f"{name:22s} back to back {base * 1e6:7.1f} us; after 1 ms {'busy' if a.busy else 'idle'} {r['1ms'] / base:5.2f}x, "
              f"after 10 ms {'busy' if a.busy else 'idle'} {r['10ms'] / base:5.2f}x", flush=True)
    print(json.dumps({"median_s": results, "repeats": a.repeats, "gaps": "busy" if a.busy else "sleep",
                      "load_avg": os.getloadavg()[0]}))


if __name__ == "__main__":
    main()
