"""bench/profile_loop.py: the grouping of profiled functions, and one short profiled run of the stack as a process."""
import cProfile
import importlib.util
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "bench" / "profile_loop.py"


@pytest.fixture(scope="module")
def prof():
    spec = importlib.util.spec_from_file_location("profile_loop", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_functions_fall_into_the_first_group_they_match(prof):
    site = "/venv/lib/python3.11/site-packages"
    assert prof.group_of(f"{site}/sensor_msgs/msg/_joint_state.py:102(__init__)") == "messages built (sent and received)"
    assert prof.group_of("~:0(<built-in method rclpy._rclpy_pybind11.publish>)") == "publish (rclpy -> DDS write)"
    assert prof.group_of("~:0(<built-in method rclpy._rclpy_pybind11.spin_once>)").startswith("executor")
    assert prof.group_of(f"{site}/torch/nn/modules/module.py:1782(_call_impl)").startswith("network call")
    assert prof.group_of("/repo/cogol_ros/learn/inputs.py:16(check_part)") == "policy inputs (checks, layout)"
    assert prof.group_of("/repo/cogol_ros/deploy/contract.py:87(by_name)") == "contract conversion and checks"
    assert prof.group_of("/repo/policy_node/pairing.py:106(offer)") == "pairing, loop, gate"
    assert prof.group_of("/repo/policy_node/policy_node.py:150(_on_state)") == "node callbacks (the rest of them)"
    assert prof.group_of("~:0(<method 'get' of 'dict' objects>)") == "other"


def test_a_profile_is_summarised_per_step(prof, tmp_path):
    p = cProfile.Profile(timer=time.thread_time_ns, timeunit=1e-9)
    p.enable()
    sum(i * i for i in range(200_000))
    p.disable()
    p.dump_stats(tmp_path / "x.prof")
    s = prof.summarise_profile(str(tmp_path / "x.prof"), steps=10, top=3)
    assert s["profiled_ms_per_step"] > 0 and len(s["top"]) == 3
    assert sum(g["share"] for g in s["groups"].values()) == pytest.approx(1.0)
    assert sum(g["ms_per_step"] for g in s["groups"].values()) == pytest.approx(s["profiled_ms_per_step"])


@pytest.mark.timeout(300)
def test_a_short_profiled_run_covers_every_node():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--steps", "600", "--skip", "100", "--top", "3"], cwd=REPO,
                          capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["profiled_steps"] == 400 and sorted(r["nodes"]) == ["belief_node", "policy_node", "sim_node"]
    for name, node in r["nodes"].items():
        assert 0 < node["profiled_ms_per_step"] < node["process_ms_per_step"] * 2, name  # the window was profiled
        assert node["groups"], name
    assert r["nodes"]["sim_node"]["groups"]["environment step (sim)"]["ms_per_step"] > 0
    assert "network call (torch, onnxruntime, numpy graph)" in r["nodes"]["belief_node"]["groups"]
