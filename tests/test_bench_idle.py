"""bench/bench_idle.py: each piece timed after each idle gap, and the script's output."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "bench" / "bench_idle.py"


def load():
    spec = importlib.util.spec_from_file_location("bench_idle", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_each_gap_times_the_piece_repeats_times_after_one_warm_up_call():
    calls = []
    r = load().timed_after_gaps(lambda: calls.append(1), 12, gaps=(0.0, 0.001))
    assert set(r) == {"0ms", "1ms"} and all(v >= 0 for v in r.values())
    assert len(calls) == 1 + 2 * 12
    t0 = __import__("time").perf_counter()
    load().busy_wait(0.002)
    assert __import__("time").perf_counter() - t0 >= 0.002


def test_the_script_prints_ratios_and_its_json():
    out = subprocess.run([sys.executable, str(SCRIPT), "--repeats", "10"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    res = json.loads(lines[-1])["median_s"]
    assert set(res) == {"serialize JointState", "build JointState", "64x64 matmul", "pipe round trip"}
    assert all(v > 0 for r in res.values() for v in r.values())
    assert sum("after 10 ms idle" in line for line in lines) == 4
    assert subprocess.run([sys.executable, str(SCRIPT), "--repeats", "3"], capture_output=True).returncode == 2
    busy = subprocess.run([sys.executable, str(SCRIPT), "--repeats", "10", "--busy"], capture_output=True, text=True,
                          timeout=120)
    assert busy.returncode == 0 and json.loads(busy.stdout.strip().splitlines()[-1])["gaps"] == "busy"
    assert "after 10 ms busy" in busy.stdout
