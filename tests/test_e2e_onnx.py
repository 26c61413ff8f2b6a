"""The node stack on an export (`cogol export`): belief and policy nodes on onnxruntime, in processes where torch
cannot be imported. A lockstep episode through ROS returns exactly what the offline evaluation of the same
export gets, and the beliefs and actions it recorded are torch's within 1e-5."""
import os
import random

import numpy as np
import pytest

from cogol_ros.deploy.bag import iter_messages
from cogol_ros.deploy.contract import layout, stamp_to_ns
from cogol_ros.deploy.onnx_export import export
from cogol_bringup.stack import StackConfig, plan, up
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.onnx_policy import OnnxPolicy
from cogol_ros.learn.policy import Policy
from helpers import lookup_logging_env, lookups_by_script
from test_onnx_export import torch_blocker

PATIENT = {"action_timeout": 10.0, "input_timeout": 5.0}
"""As in test_e2e_stack: a late answer on a loaded machine waits instead of becoming a safe action."""


def domain() -> int:
    return random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    return export(checkpoint, tmp_path_factory.mktemp("export") / "tracking")


def recorded(bag) -> dict[int, dict]:
    """stamp -> {state, situation, belief, action} vectors of one recorded episode."""
    lay = layout("tracking")
    steps: dict[int, dict] = {}
    for m in iter_messages(bag, ["state", "situation", "belief", "action"]):
        topic = m.topic.rsplit("/", 1)[-1]
        h = m.msg.header
        step = steps.setdefault(stamp_to_ns(h.stamp.sec, h.stamp.nanosec), {})
        if topic == "state":
            step[topic] = lay.joint_to_state(list(m.msg.name), m.msg.position, m.msg.velocity)
        elif topic == "action":
            step[topic] = np.array(m.msg.effort)
        else:
            step[topic] = np.array(m.msg.position)
    return steps


@pytest.mark.timeout(240)
@pytest.mark.parametrize("compose", [False, True], ids=["separate", "agent"])
def test_lockstep_on_onnx_without_torch_equals_offline_eval_of_the_export(checkpoint, exported, tmp_path,
                                                                          monkeypatch, compose):
    folder = exported.paths["actor"].parent
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [torch_blocker(tmp_path / "block"),
                                                                   os.environ.get("PYTHONPATH")])))
    bag = tmp_path / "bag"
    cfg = StackConfig(str(folder), z=[3.0], seed=5, episodes=1, record=str(bag), domain_id=domain(),
                      namespace=f"/e2e_onnx_{int(compose)}", compose=compose, **PATIENT)
    assert ("agent" in dict(plan(cfg))) == compose and cfg.uses_belief
    result = up(cfg, log=print, timeout=200)
    assert result["exit_codes"]["sim_node"] == 0 and len(result["returns"]) == 1
    assert result["episodes"][0]["safe_actions"] == 0
    offline = evaluate_policy(OnnxPolicy.load(folder), "tracking", [[3.0]], episodes=1, seed=5)
    assert result["returns"][0] == pytest.approx(offline["per_z"][0]["mean"], abs=1e-9)
    # what the onnx nodes published, against torch fed the same recorded situations and states
    steps = recorded(bag)
    assert len(steps) == 200 and all(len(s) == 4 for s in steps.values())
    torch_policy = Policy.load(checkpoint)
    torch_policy.reset()
    worst = {"belief": 0.0, "action": 0.0}
    for stamp in sorted(steps):
        s = steps[stamp]
        b = torch_policy.update_belief(s["situation"])[0]
        a = torch_policy.act_from(s["state"], s["situation"], s["belief"])[0]
        worst["belief"] = max(worst["belief"], float(np.abs(b - s["belief"]).max()))
        worst["action"] = max(worst["action"], float(np.abs(a - s["action"]).max()))
    assert worst["belief"] <= 1e-5 and worst["action"] <= 1e-5, worst


@pytest.mark.timeout(240)
def test_cogol_up_on_an_export_never_imports_torch(exported, tmp_path):
    """`cogol up EXPORT` where torch is not installed: the launcher (its parser, its reading of the export) and every
    node run, the episode ends, exit 0; and no process of the stack even tries to import torch (the blocker logs
    each attempt before it fails it), which also keeps the launcher free of torch's hundreds of MB."""
    import subprocess
    import sys
    from pathlib import Path

    folder = exported.paths["actor"].parent
    block, log = tmp_path / "block", tmp_path / "torch_imports.log"
    (block / "torch").mkdir(parents=True)
    (block / "torch" / "__init__.py").write_text(
        "import os, sys\nwith open(os.environ['TORCH_IMPORT_LOG'], 'a') as f:\n    f.write(' '.join(sys.argv) + '\\n')\n"
        "raise ImportError('torch is not installed (blocked by a test)')\n")
    env = {**os.environ, "TORCH_IMPORT_LOG": str(log), "PYTHONPATH": os.pathsep.join(
        filter(None, [str(block), os.environ.get("PYTHONPATH")]))}
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", str(folder), "--z", "3.0", "--episodes", "1",
                           "--domain-id", str(domain()), "--namespace", f"/up_onnx_{os.getpid()}",
                           "--action-timeout", "10", "--input-timeout", "5"],
                          cwd=repo, env=env, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    assert "1 episodes, mean return" in proc.stdout and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert not log.exists(), log.read_text()


@pytest.mark.timeout(240)
@pytest.mark.parametrize("compose", [False, True], ids=["separate", "agent"])
def test_belief_and_policy_nodes_on_an_export_import_neither_gymnasium_nor_mujoco_nor_torch(exported, tmp_path,
                                                                                           compose):
    """`cogol up EXPORT`: every process logs each time it looks for gymnasium, MuJoCo or torch (a sitecustomize on
    PYTHONPATH, the imports themselves go on). The belief and policy nodes (or the composed agent) never look for
    any of them: the message layout comes from the export (`cogol.layout`), not the env's module, and `import
    cogol_ros` leaves gymnasium alone; the sim, which steps the MuJoCo env, logs both, so the logger works."""
    import subprocess
    import sys
    from pathlib import Path

    folder = exported.paths["actor"].parent
    env, log = lookup_logging_env(tmp_path, ("gymnasium", "mujoco", "torch"))
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", str(folder), "--z", "3.0", "--episodes", "1",
                           "--domain-id", str(domain()), "--namespace", f"/lean_{os.getpid()}_{int(compose)}",
                           "--action-timeout", "10", "--input-timeout", "5", *(["--compose"] if compose else [])],
                          cwd=repo, env=env, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-3000:])
    by_node = lookups_by_script(log)
    nodes = ("agent",) if compose else ("belief_node", "policy_node")
    assert {n: by_node[n] for n in nodes if n in by_node} == {}, by_node
    assert {"gymnasium", "mujoco"} <= by_node.get("sim_node", set()), by_node
