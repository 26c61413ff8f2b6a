"""bench/bench_loop.py: its pure helpers, and one tiny run of the whole benchmark as a process."""
import importlib.util
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "bench" / "bench_loop.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_loop", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_step_periods_leave_out_the_gap_between_episodes(bench):
    stamps = {"ep0": [3_000_000, 1_000_000, 2_000_000], "ep1": [9_000_000_000, 9_004_000_000], "ep2": [5]}
    assert bench.step_periods(stamps) == pytest.approx([1e-3, 1e-3, 4e-3])
    assert bench.step_periods({}).size == 0


def test_percentiles_and_episodes(bench):
    p = bench.percentiles_ms(np.arange(1, 101) * 1e-3)
    assert p["p50_ms"] == pytest.approx(50.5) and p["mean_ms"] == pytest.approx(50.5)
    with pytest.raises(ValueError, match="no samples"):
        bench.percentiles_ms([])
    assert bench.episodes_for(2000, 200) == (10, 200)
    assert bench.episodes_for(50, 200) == (1, 50)
    with pytest.raises(ValueError, match="at least 2"):
        bench.episodes_for(1, 200)


def test_proc_parsing(bench):
    tck = os.sysconf("SC_CLK_TCK")
    stat = f"42 (python -m x) S 1 42 42 0 -1 4194304 1 0 0 0 {3 * tck} {tck} 0 0 20 0 1 0"
    assert bench.proc_cpu_s(stat) == pytest.approx(4.0)
    assert bench.proc_cpu_s(Path("/proc/self/stat").read_text()) >= 0.0
    assert bench.node_of("/venv/bin/python\0-m\0policy_node.belief_node\0--ros-args\0") == "belief"
    assert bench.node_of("python\0-m\0sim_node.sim_node\0") == "sim"
    assert bench.node_of("python\0bench/anchor_pair.py\0--role\0source\0") is None
    assert bench.node_of("python\0-m\0policy_node.agent\0") == "agent"  # --compose: belief + policy
    assert bench.main_thread_wakes("Name:\tpython\nvoluntary_ctxt_switches:\t1234\n"
                                   "nonvoluntary_ctxt_switches:\t5\n") == 1234
    assert bench.main_thread_wakes(Path("/proc/self/status").read_text()) >= 0


@pytest.mark.timeout(150)
@pytest.mark.parametrize("backend", ["torch", "onnx", "numpy"])
def test_a_tiny_run_prints_its_numbers(backend):
    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps", "50", "--pings", "200", "--domain", str(domain),
                           "--backend", backend], cwd=REPO, capture_output=True, text=True, timeout=140)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    r = json.loads(lines[-1])
    assert lines[1].startswith("bare pair round trip") and lines[3].startswith("lockstep loop period")
    pp, loop = r["pingpong"], r["loop"]
    assert pp["n"] == 200 and 0 < pp["rtt_p50_ms"] <= pp["rtt_p99_ms"] and pp["pinger_cpu_ms_per_rtt"] > 0
    assert loop["steps"] == loop["rewards_heard"] == 50 and loop["periods"] == 49
    assert 0 < loop["period_p50_ms"] <= loop["period_p99_ms"] and loop["steps_per_s"] > 0
    assert sorted(r["nodes"]) == ["belief", "policy", "sim"]
    for name, v in r["nodes"].items():
        assert 0 < v["latency_p50_ms"] <= v["latency_p99_ms"], name
    assert r["ratio_period_to_rtt_p50"] == pytest.approx(loop["period_p50_ms"] / pp["rtt_p50_ms"])
    # the pair runs on the nodes' executor; its own lockstep period is at least its round trip
    assert pp["rtt_p50_ms"] <= pp["period_p50_ms"] and r["executor"] == "events" and r["rt_priority"] == 0
    assert r["ratio_period_to_pair_period_p50"] == pytest.approx(loop["period_p50_ms"] / pp["period_p50_ms"])
    assert r["compose"] is False and r["executor"] in ("events", "single") and "aim of 3" in lines[-3]
    assert r["domain"] == domain and r["backend"] == backend and f"and {backend}" in lines[-3]
    assert r["nodes"]["belief"]["backend"] == r["nodes"]["policy"]["backend"] == backend  # the nodes' diagnostics


@pytest.mark.timeout(150)
def test_a_tiny_realtime_run_is_the_composed_agent_on_the_export():
    """--realtime: the stack as `cogol up EXPORT --realtime` runs it (composed, onnxruntime, SCHED_FIFO 20 where
    permitted, locked memory); the executor's wakes per step are reported for each process."""
    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps", "50", "--pings", "200", "--domain", str(domain),
                           "--realtime"], cwd=REPO, capture_output=True, text=True, timeout=140)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["realtime"] and r["compose"] and r["backend"] == "onnx" and r["rt_priority"] == 20
    assert {"agent", "sim"} <= set(r["nodes"]) and r["loop"]["rewards_heard"] == 50
    assert all(v["wakes_per_step"] is None or v["wakes_per_step"] >= 0 for v in r["nodes"].values())
    assert "the real-time configuration" in proc.stdout
