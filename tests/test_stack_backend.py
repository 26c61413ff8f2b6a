"""The stack's `backend` (`cogol up --backend`, launch `backend:=`): it reaches the belief and policy nodes (and
the composed agent) as their `backend` parameter, a backend that cannot run the agent file is refused before any
node starts with one line saying what to give, and `cogol up EXPORT --backend numpy` runs its episode on numpy."""
import importlib.util
import os
import random
import re
import subprocess
import sys
import types
from pathlib import Path

import pytest
from helpers import lookup_logging_env, lookups_by_script

from cogol_bringup.stack import StackConfig, launch_config, plan, processes
from cogol_ros.deploy.onnx_export import export

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "cogol_ros" / "assets"
ASSET = str(ASSETS / "tracking_cogol.safetensors")
RULE = str(ASSETS / "inventory_ewma.json")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return str(export(ASSET, tmp_path_factory.mktemp("export") / "tracking").paths["actor"].parent)


def _agent_params(cfg) -> dict[str, dict]:
    return {p.name: p.parameters for p in processes(cfg) if p.name in ("belief_node", "policy_node", "agent")}


@pytest.mark.parametrize("backend", ["numpy", "onnx"])
def test_the_backend_reaches_the_belief_and_policy_nodes_and_the_composed_agent(folder, backend):
    separate = StackConfig(folder, backend=backend)
    assert {n: p["backend"] for n, p in _agent_params(separate).items()} == \
        {"belief_node": backend, "policy_node": backend}
    composed = StackConfig(folder, backend=backend, compose=True)
    assert {n: p["backend"] for n, p in _agent_params(composed).items()} == {"agent": backend}
    assert all("backend" not in p.parameters for p in processes(composed) if p.name == "sim_node")
    # the launch argument gives what the option gives; none given is auto, as the nodes' own default
    assert plan(launch_config({"agent": folder, "backend": backend})) == plan(separate)
    assert plan(launch_config({"agent": folder, "backend": backend, "compose": "true"})) == plan(composed)
    assert {p["backend"] for p in _agent_params(launch_config({"agent": folder})).values()} == {"auto"}
    assert "--ros-args" in dict(plan(separate))["policy_node"] and \
        f"backend:={backend}" in dict(plan(separate))["policy_node"]


def test_the_launch_file_gives_the_nodes_its_backend_argument(folder, monkeypatch):
    """With launch and launch_ros present (faked, as in test_launch), `backend:=numpy` is a declared argument
    (default auto) and the belief and policy Node actions carry it in their parameters."""
    from test_launch import FakeLaunch

    FakeLaunch(monkeypatch)
    spec = importlib.util.spec_from_file_location("cogol_launch_backend",
                                                  REPO / "cogol_bringup" / "launch" / "cogol.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    desc = mod.generate_launch_description()
    declared = {a.args[0]: a.default_value for a in desc.args[0] if type(a).__name__ == "DeclareLaunchArgument"}
    assert declared["backend"] == "auto"
    context = types.SimpleNamespace(launch_configurations={"agent": folder, "backend": "numpy"})
    nodes = [e for e in desc.args[0][-1].function(context) if type(e).__name__ == "Node"]
    assert {n.executable: n.parameters[0].get("backend") for n in nodes} == \
        {"belief_node": "numpy", "policy_node": "numpy", "sim_node": None}


@pytest.mark.parametrize("agent, backend, words", [
    (ASSET, "numpy", r"^backend numpy runs an export, and .*tracking_cogol\.safetensors is none: write one with "
                     r"`cogol export"),
    (ASSET, "onnx", r"^backend onnx runs an export, and .* is none: write one with `cogol export"),
    ("EXPORT", "torch", r"is an ONNX export: backend torch runs the \.safetensors checkpoint it came from"),
    (RULE, "numpy", r"^backend numpy: .*inventory_ewma\.json is an agent with its own memory.*give no backend"),
    (ASSET, "tensorrt", r"^backend must be one of auto, torch, onnx, numpy, got 'tensorrt'")])
def test_a_backend_that_cannot_run_the_agent_is_refused_in_one_line(folder, agent, backend, words):
    agent = folder if agent == "EXPORT" else agent
    for make in (lambda: StackConfig(agent, backend=backend), lambda: launch_config({"agent": agent, "backend": backend})):
        with pytest.raises(ValueError, match=words) as e:
            make()
        assert "\n" not in str(e.value)


def test_backend_onnx_where_onnxruntime_is_not_installed_is_refused_naming_numpy(folder, monkeypatch):
    from cogol_ros.learn import backends

    monkeypatch.setattr(backends, "onnxruntime_installed", lambda: False)
    with pytest.raises(ValueError, match="onnxruntime is not installed here: give backend numpy"):
        StackConfig(folder, backend="onnx")
    assert _agent_params(StackConfig(folder, backend="numpy"))["policy_node"]["backend"] == "numpy"


def test_realtime_and_fleet_take_the_backend_as_they_can(folder):
    """realtime: the composed agent on the export's graphs, on the backend given (torch is refused on an export);
    a fleet runs an agent file, which takes none."""
    rt = StackConfig(folder, realtime=True, backend="numpy")
    assert _agent_params(rt) == {"agent": {**_agent_params(rt)["agent"], "backend": "numpy"}}
    with pytest.raises(ValueError, match="backend torch runs the .safetensors"):
        StackConfig(folder, realtime=True, backend="torch")
    with pytest.raises(ValueError, match="fleet: feed, compose, realtime and backend are for the one-warehouse"):
        StackConfig(str(ASSETS / "lost_sales_scaled.safetensors"), env="lost_sales", fleet="generate:1,2,10",
                    backend="numpy")


def test_cogol_up_refuses_numpy_on_a_checkpoint_before_starting_anything(capsys):
    from cogol_ros.cli import main

    assert main(["up", ASSET, "--backend", "numpy", "--namespace", f"/refused_{os.getpid()}"]) == 2
    err = capsys.readouterr()
    lines = [line for line in err.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("cogol: error: backend numpy runs an export"), err.err
    assert "episode" not in err.out
    with pytest.raises(SystemExit) as e:
        main(["up", ASSET, "--backend", "tensorrt"])
    assert e.value.code == 2 and "invalid choice: 'tensorrt'" in capsys.readouterr().err


@pytest.mark.timeout(240)
@pytest.mark.parametrize("compose", [False, True], ids=["separate", "agent"])
def test_cogol_up_backend_numpy_runs_the_episode_on_numpy(folder, tmp_path, compose):
    """`cogol up EXPORT --backend numpy` where onnxruntime is installed: the episode ends with no safe action and
    the return the offline evaluation of `NumpyPolicy` gets, and the belief and policy nodes (or the composed
    agent) load the numpy backend and never even look for onnxruntime or torch (a sitecustomize logs each look-up),
    as on onnx, auto's choice here, they would."""
    from cogol_ros.learn.evaluate import evaluate_policy
    from cogol_ros.learn.numpy_policy import NumpyPolicy

    env, log = lookup_logging_env(tmp_path, ("torch", "onnxruntime", "cogol_ros.learn.numpy_policy"))
    domain = random.SystemRandom().randint(1, 100)
    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", folder, "--backend", "numpy", "--z", "3.0",
                           "--seed", "5", "--episodes", "1", "--domain-id", str(domain),
                           "--namespace", f"/up_numpy_{os.getpid()}_{int(compose)}", "--action-timeout", "10",
                           "--input-timeout", "5", *(["--compose"] if compose else [])],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    ends = re.findall(r"episode \S+: return (-?[\d.]+) over (\d+) steps, (\d+) safe actions", proc.stdout)
    assert len(ends) == 1, proc.stdout[-2000:]
    ret, steps, safe = float(ends[0][0]), int(ends[0][1]), int(ends[0][2])
    assert safe == 0 and steps == 200
    offline = evaluate_policy(NumpyPolicy.load(folder), "tracking", [[3.0]], episodes=1, seed=5)
    assert ret == pytest.approx(offline["per_z"][0]["mean"], abs=0.006)  # printed to 2 decimals
    looked = lookups_by_script(log)
    nodes = ("agent",) if compose else ("belief_node", "policy_node")
    assert {n: looked.get(n) for n in nodes} == dict.fromkeys(nodes, {"cogol_ros.learn.numpy_policy"}), looked
