"""bench/bench_deploy.py: its /proc parsing, and one tiny run of torch, onnxruntime and numpy as a process."""
import importlib.util
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "bench" / "bench_deploy.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_deploy", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_rss_and_medians(bench):
    assert bench.rss_kb("Name:\tpython\nVmPeak:\t  900 kB\nVmRSS:\t  123456 kB\nThreads: 4\n") == 123456
    assert bench.rss_kb("Name:\tzombie\n") == 0
    assert bench.rss_kb(Path("/proc/self/status").read_text()) > 1000
    assert bench.median_or_none([3.0, None, 1.0, float("nan"), 2.0]) == 2.0
    assert bench.median_or_none([None]) is None
    maps = "7f00-7f10 r-xp 0 08:01 1 /venv/lib/python3.11/site-packages/onnxruntime/capi/libonnxruntime.so.1\n"
    assert bench.mapped_runtimes(maps) == ["onnxruntime"] and bench.mapped_runtimes("") == []


@pytest.mark.timeout(300)
def test_a_tiny_run_compares_the_backends():
    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    # 1000 steps (about 3 s of lockstep), so that a monitor whose subscription matches late still hears actions: with
    # 200 one fresh-clone CI run recorded no first action on one backend (most likely a late match; not reproduced)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps", "1000", "--repeats", "1", "--calls", "300",
                           "--domain", str(domain)],
                          cwd=REPO, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [run["backend"] for run in r["runs"]] == ["torch", "onnx", "numpy"]
    for b in ("torch", "onnx", "numpy"):
        assert r[b]["first_action_s"] > 0 and r[b]["safe_actions"] == 0
        for name in ("belief", "policy"):
            node = r[b]["nodes"][name]
            # ready_s is when the monitor's graph shows the node's output: no bound against the first action, since
            # that discovery can lag the actions on a loaded machine (one CI run: 4.4 s against a first action at 1.6 s)
            assert node["rss_mb"] > 20 and node["ready_s"] is not None and node["ready_s"] > 0, (b, name, node)
    ratio = r["ratio_onnx_to_torch"]["nodes"]["belief"]["rss_mb"]
    assert ratio == pytest.approx(r["onnx"]["nodes"]["belief"]["rss_mb"] / r["torch"]["nodes"]["belief"]["rss_mb"])
    assert ratio < 1.0  # a node without torch holds less
    for name in ("belief", "policy"):  # each ran the runtime it is said to
        assert [r[b]["nodes"][name]["mapped"] for b in ("torch", "onnx", "numpy")] == [["torch"], ["onnxruntime"], []]
        assert r["ratio_numpy_to_onnx"]["nodes"][name]["rss_mb"] < 1.0  # and without onnxruntime, less again
    assert r["anchor_mb"] > 20 and "anchor `python -c" in proc.stdout
    assert "first action" in proc.stdout and "load average" in proc.stdout
    for b in ("torch", "onnx", "numpy"):  # `cogol up` itself, sampled while its nodes ran its one episode
        launcher = r[b]["launcher"]
        assert launcher["returncode"] == 0 and 20 < launcher["rss_mb"] <= launcher["max_mb"], (b, launcher)
    assert "launcher `cogol up` on onnx" in proc.stdout
    calls = r["calls_us"]
    for name in ("torch", "traced", "onnx", "numpy"):
        assert calls[name]["update_belief"] > 0 and calls[name]["act_from"] > 0
    assert calls["ratio_to_torch"]["onnx"]["act_from"] == pytest.approx(calls["onnx"]["act_from"]
                                                                        / calls["torch"]["act_from"])
