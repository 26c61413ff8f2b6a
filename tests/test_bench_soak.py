"""bench/bench_soak.py: the per-step figures from reception times, the CDR stamp, and one short soak as a process."""
import importlib.util
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "bench" / "bench_soak.py"
MS = 1_000_000


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_soak", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_late_and_missing_actions_are_missed_deadlines(bench):
    t0 = 10**18
    stamps = [t0 + k * 10 * MS for k in range(6)] + [t0 + 5 * 10 * MS + 2000 * MS]  # then a new episode, 2 s on
    states = {s: s + MS // 10 for s in stamps}
    actions = {s: s + 2 * MS for s in stamps}
    actions[stamps[2]] = stamps[2] + 11 * MS  # later than one period
    del actions[stamps[4]]                      # never came
    f = bench.step_figures(states, actions, 0.010)
    assert (f["steps"], f["actions"], f["late"], f["missing"], f["missed_deadlines"]) == (7, 6, 1, 1, 2)
    assert f["latency"]["max_ms"] == pytest.approx(11.0) and f["latency"]["max_ratio"] == pytest.approx(1.1)
    assert f["latency"]["p50_ratio"] == pytest.approx(0.2)
    assert f["tick"]["max_ratio"] == pytest.approx(1.0)  # the gap between episodes is no tick
    assert bench.verdict(f) == {"no_missed_deadline": False, "p99_below_quarter_period": False}
    warm = bench.step_figures(states, actions, 0.010, warmup_ns=25 * MS)  # steps 0-2 dropped
    assert warm["steps"] == 4 and warm["late"] == 0 and warm["missing"] == 1
    on_time = {s: s + 2 * MS for s in stamps}
    assert bench.verdict(bench.step_figures(states, on_time, 0.010)) == {"no_missed_deadline": True,
                                                                         "p99_below_quarter_period": True}
    with pytest.raises(ValueError, match="no state heard"):
        bench.step_figures({}, {}, 0.01)


def test_the_stamp_is_read_from_the_serialised_header(bench):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from node_runtime.messages import header

    stamp = 1_797_459_134_097_437_128
    raw = serialize_message(JointState(header=header(stamp, "ep3.abc"), name=["robot"], position=[0.5]))
    assert bench.cdr_stamp_ns(raw) == stamp
    with pytest.raises(ValueError, match="not a CDR message"):
        bench.cdr_stamp_ns(b"\x00\x01")


def test_stages_split_a_step_by_the_publishers_stamps(bench):
    t0 = 10**18
    steps = [t0 + k * 10 * MS for k in range(4)]
    written = {"state": {s: s + MS // 10 for s in steps}, "situation": {s: s + MS // 5 for s in steps},
               "belief": {s: s + 3 * MS for s in steps}, "action": {s: s + 2 * MS for s in steps[1:]}}
    f = bench.stage_figures(written)  # step 0 has no action: left out
    assert list(f) == [w for _, w in bench.STAGES] + ["step stamp to the action written"]
    assert f["the sim wrote c_t (after s_t)"]["p50_ms"] == pytest.approx(0.2)
    assert f["the belief node wrote b_t"]["p99_ms"] == pytest.approx(2.8)
    assert f["the policy wrote a_t"]["p50_ms"] == pytest.approx(-1.0)  # acted before the belief went out
    assert f["step stamp to the action written"]["p50_ms"] == pytest.approx(2.0)
    assert bench.stage_figures({}) == {} and bench.stage_figures(written, warmup_ns=10**12) == {}


@pytest.mark.timeout(240)
def test_a_short_soak_prints_its_figures():
    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--seconds", "3", "--rates", "50", "--layouts", "separate",
                           "--warmup", "1", "--domain", str(domain), "--stages", "--rt-priority", "5"], cwd=REPO, capture_output=True, text=True,
                          timeout=220)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    r, (pair,) = out["runs"], out["anchors"]
    assert len(r) == 1 and r[0]["rate_hz"] == 50 and r[0]["layout"] == "separate"
    f = r[0]
    assert f["steps"] >= 100 and f["actions"] + f["missing"] == f["steps"]  # 4 s at 50 Hz, one second dropped
    assert f["tick"]["p50_ratio"] == pytest.approx(1.0, abs=0.1)  # the sim holds its rate
    assert 0 < f["latency"]["p50_ms"] <= f["latency"]["p99_ms"] <= f["latency"]["max_ms"]
    assert {"sim", "belief", "policy"} <= set(f["cpu_share"])
    assert 0 <= f["sim_missed_deadlines"] <= 4 * 50 + 50  # the sim's own count, over the run (warm-up included)
    assert "missed deadlines" in proc.stdout and "CPU share" in proc.stdout
    assert f["rt_priority"] == 5 and f["stages"]["step stamp to the action written"]["p50_ms"] > 0
    assert "stage the belief node wrote b_t" in proc.stdout
    # the bare pair at the same rate and priority (anchor_pair.py), measured the same way, and the run against it
    assert pair["rate_hz"] == 50 and pair["rt_priority"] == 5 and pair["executor"] == "events"
    assert pair["steps"] >= 100 and pair["actions"] + pair["missing"] == pair["steps"]
    assert pair["tick"]["p50_ratio"] == pytest.approx(1.0, abs=0.1) and pair["latency"]["p50_ms"] > 0
    v = f["vs_anchor"]
    assert v["latency_p50_ratio"] == pytest.approx(f["latency"]["p50_ms"] / pair["latency"]["p50_ms"])
    assert v["late"] == {"stack": f["late"], "pair": pair["late"]}
    assert v["pair_misses"] == [k for k, ok in pair["aims"].items() if not ok]
    assert "bare pair (anchor_pair.py" in proc.stdout and "against the bare pair: latency p50" in proc.stdout


@pytest.mark.timeout(240)
def test_a_short_realtime_soak_runs_the_composed_agent_on_an_export():
    """--realtime: the checkpoint is exported first, the layout is compose, SCHED_FIFO 20 for the stack and the pair."""
    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--seconds", "2", "--rates", "50", "--warmup", "1",
                           "--domain", str(domain), "--realtime"], cwd=REPO, capture_output=True, text=True, timeout=220)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    (f,), (pair,) = out["runs"], out["anchors"]
    assert f["realtime"] and f["layout"] == "compose" and f["rt_priority"] == 20 and pair["rt_priority"] == 20
    assert {"sim", "agent"} <= set(f["cpu_share"]) and f["steps"] >= 50
    assert "(cogol up --realtime)" in proc.stdout
