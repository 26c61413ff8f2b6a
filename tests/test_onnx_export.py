"""`cogol export` and the onnxruntime backend: the graphs act as the checkpoint does, carry their description,
refuse what they cannot run, and run without torch."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from cogol_ros.cli import main as cogol
from cogol_ros.deploy import onnx_export
from cogol_ros.deploy.contract import Layout, belief_names, layout
from cogol_ros.envs import get_spec, make_vec
from cogol_ros.learn import backends
from cogol_ros.learn import checkpoint as ckpt
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.onnx_policy import ACTOR_FILE, ENCODER_FILE, ExportError, OnnxPolicy, read_meta
from cogol_ros.learn.policy import Policy

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "cogol_ros" / "assets"
SHIPPED = ["tracking_cogol", "inventory_cogol", "tracking_situational"]
TOL = 1e-5


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """Each shipped checkpoint exported once."""
    root = tmp_path_factory.mktemp("exports")
    return {name: onnx_export.export(ASSETS / f"{name}.safetensors", root / name) for name in SHIPPED}


def record_episodes(policy: Policy, env: str, z: np.ndarray, episodes: int, seed: int, env_kwargs: dict):
    """Roll out the torch policy (batched over episodes) and keep, per step, what it saw and did:
    states, situations, beliefs, actions (steps, episodes, dim)."""
    policy = policy.with_streams(episodes)
    vec = make_vec(env, num_envs=episodes, z=z, autoreset=False, **env_kwargs)
    obs, _ = vec.reset(seed=seed)
    policy.reset()
    rec = {"state": [], "situation": [], "belief": [], "action": []}
    while True:
        b = policy.update_belief(obs["situation"]) if policy.uses_belief else None
        a = policy.act_from(obs["state"], obs["situation"], b)
        for k, v in (("state", obs["state"]), ("situation", obs["situation"]), ("belief", b), ("action", a)):
            rec[k].append(None if v is None else np.array(v))
        obs, _, terminated, truncated, _ = vec.step(a)
        if (terminated | truncated).all():
            return rec


@pytest.mark.parametrize("name", SHIPPED)
def test_beliefs_and_actions_equal_torch_on_recorded_episodes(exports, name):
    """The episodes torch ran, replayed step by step through the export: every belief and every action
    within 1e-5 of torch's (the whole episode, so a hidden state that drifted would show)."""
    torch_policy = Policy.load(ASSETS / f"{name}.safetensors")
    meta = torch_policy.meta
    spec = get_spec(meta["env"], **meta.get("env_kwargs", {}))
    rec = record_episodes(torch_policy, meta["env"], spec.z_set("test")[-1], 4, 11, meta.get("env_kwargs", {}))
    onnx_policy = OnnxPolicy.load(exports[name].paths["actor"].parent, num_streams=4)
    onnx_policy.reset()
    worst = {"belief": 0.0, "action": 0.0}
    for t in range(len(rec["state"])):
        b = onnx_policy.update_belief(rec["situation"][t]) if onnx_policy.uses_belief else None
        if b is not None:
            worst["belief"] = max(worst["belief"], float(np.abs(b - rec["belief"][t]).max()))
        # the action from the torch episode's own inputs: each step is judged on its own
        a = onnx_policy.act_from(rec["state"][t], rec["situation"][t], rec["belief"][t])
        worst["action"] = max(worst["action"], float(np.abs(a - rec["action"][t]).max()))
    assert len(rec["state"]) == meta["episode_length"]
    assert worst["action"] <= TOL and worst["belief"] <= TOL, worst
    assert onnx_policy.uses_belief == torch_policy.uses_belief


def test_offline_evaluation_of_the_export_equals_the_checkpoint(exports):
    """`evaluate_policy` takes the export as it takes the checkpoint; returns agree to float32 rounding."""
    a = evaluate_policy(Policy.load(ASSETS / "tracking_cogol.safetensors"), "tracking", [[3.0]], episodes=3, seed=2)
    b = evaluate_policy(OnnxPolicy.load(exports["tracking_cogol"].paths["actor"].parent), "tracking", [[3.0]],
                        episodes=3, seed=2)
    assert b["per_z"][0]["returns"] == pytest.approx(a["per_z"][0]["returns"], rel=1e-4)


def test_metadata_carries_the_contract_names_and_the_normaliser(exports):
    out = exports["tracking_cogol"].paths["actor"].parent
    tensors, meta = ckpt.load(ASSETS / "tracking_cogol.safetensors", kind="policy")
    actor = {p.key: p.value for p in onnx.load(out / ACTOR_FILE).metadata_props}
    enc = {p.key: p.value for p in onnx.load(out / ENCODER_FILE).metadata_props}
    assert actor["cogol.graph"] == "actor" and enc["cogol.graph"] == "encoder_step"
    assert json.loads(actor["cogol.meta"]) == json.loads(json.dumps(meta)) == read_meta(out)
    assert actor["cogol.source_sha256"] == enc["cogol.source_sha256"]
    io = json.loads(actor["cogol.io"])
    assert io["inputs"]["agent_input"]["channels"] == meta["obs_layout"]
    assert io["inputs"]["agent_input"]["topics"] == ["state", "situation", "belief"]
    assert io["outputs"]["action"]["joints"] == list(layout("tracking").action_joints)
    # the message layout a node on the export parses with, without the env's module (tests/test_e2e_onnx.py)
    assert Layout.from_dict(json.loads(actor["cogol.layout"])) == layout("tracking")
    assert OnnxPolicy.load(out).message_layout == json.loads(enc["cogol.layout"]) == layout("tracking").to_dict()
    enc_io = json.loads(enc["cogol.io"])
    assert enc_io["outputs"]["belief"]["channels"] == belief_names(4)
    assert enc_io["inputs"]["situation"]["channels"] == meta["situation_names"]
    norm = json.loads(actor["cogol.normalizer"])
    assert norm["mean"] == pytest.approx(tensors["actor.obs_norm.mean"].tolist())
    assert norm["var"] == pytest.approx(tensors["actor.obs_norm.var"].tolist())
    enc_norm = json.loads(enc["cogol.normalizer"])
    assert enc_norm["c_std"] == pytest.approx(tensors["vae.c_std"].tolist())
    assert enc_norm["delta_mean"] == pytest.approx(tensors["vae.delta_mean"].tolist())
    assert [i.name for i in onnx.load(out / ENCODER_FILE).graph.input] == ["situation", "hidden"]


def test_bad_inputs_get_the_errors_torch_gives(exports):
    torch_policy = Policy.load(ASSETS / "tracking_cogol.safetensors")
    onnx_policy = OnnxPolicy.load(exports["tracking_cogol"].paths["actor"].parent)
    s, c, b = np.zeros(3), np.array([1.0, 0.0]), np.zeros(4)
    cases = [lambda p: p.update_belief([np.nan, 0.0]), lambda p: p.update_belief([1.0, 0.0, 0.0]),
             lambda p: p.act_from(s, c, [0, 0, 0]), lambda p: p.act_from([1e39, 0, 0], c, b),
             lambda p: p.act_from(s, c, None)]
    for case in cases:
        with pytest.raises(ValueError) as t:
            case(torch_policy)
        with pytest.raises(ValueError) as o:
            case(onnx_policy)
        assert str(o.value) == str(t.value)
    assert np.array_equal(onnx_policy.safe_action, torch_policy.safe_action)


def test_graphs_that_drift_from_torch_are_not_written(tmp_path, monkeypatch):
    """The export checks its graphs against torch: an actor graph of other weights is refused, and an earlier
    export in the folder stays as it was."""
    out = tmp_path / "x"
    onnx_export.export(ASSETS / "tracking_situational.safetensors", out)
    before = (out / ACTOR_FILE).read_bytes()
    real = onnx_export._modules

    def perturbed(policy):
        actor, enc = real(policy)
        other = Policy.load(ASSETS / "tracking_situational.safetensors").actor
        with __import__("torch").no_grad():
            other.actor.head.bias.add_(1e-3)
        return other, enc

    monkeypatch.setattr(onnx_export, "_modules", perturbed)
    with pytest.raises(ExportError, match="differ from torch.*nothing was written"):
        onnx_export.export(ASSETS / "tracking_situational.safetensors", out)
    assert (out / ACTOR_FILE).read_bytes() == before


def test_what_cannot_be_exported_or_run_is_refused_clearly(exports, tmp_path):
    with pytest.raises(ExportError, match="rule file has no network"):
        onnx_export.export(ASSETS / "inventory_ewma.json", tmp_path / "r")
    cogol_dir = exports["tracking_cogol"].paths["actor"].parent
    situational = exports["tracking_situational"].paths["actor"]
    # graphs of two checkpoints in one folder
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    (mixed / ACTOR_FILE).write_bytes(situational.read_bytes())
    (mixed / ENCODER_FILE).write_bytes((cogol_dir / ENCODER_FILE).read_bytes())
    with pytest.raises(ExportError, match="different checkpoints"):
        OnnxPolicy.load(mixed)
    # a plain ONNX model without the metadata
    plain = tmp_path / "plain.onnx"
    model = onnx.load(situational)
    del model.metadata_props[:]
    onnx.save(model, plain)
    with pytest.raises(ExportError, match="not a cogol-ros export"):
        OnnxPolicy.load(plain)
    with pytest.raises(ExportError, match="no actor.onnx"):
        OnnxPolicy.load(tmp_path)
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(ExportError, match="not a readable ONNX model"):
        OnnxPolicy.load(tmp_path / "junk.onnx")
    # the policy node's graph alone: the belief node's is missing
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / ACTOR_FILE).write_bytes((cogol_dir / ACTOR_FILE).read_bytes())
    assert OnnxPolicy.load(alone / ACTOR_FILE, needs=("actor",)).uses_belief
    with pytest.raises(ExportError, match="no encoder_step.onnx"):
        OnnxPolicy.load(alone / ACTOR_FILE, needs=("encoder_step",))
    # backends
    assert backends.resolve(cogol_dir) == "onnx" and backends.resolve(ASSETS / "tracking_cogol.safetensors") == "torch"
    with pytest.raises(ValueError, match="cogol export"):
        backends.resolve(ASSETS / "tracking_cogol.safetensors", "onnx")
    with pytest.raises(ValueError, match="backend torch runs the .safetensors"):
        backends.resolve(cogol_dir, "torch")
    with pytest.raises(ValueError, match="backend must be one of"):
        backends.resolve(cogol_dir, "tensorrt")


def test_cogol_export_command(tmp_path, capsys):
    out = tmp_path / "e"
    assert cogol(["export", str(ASSETS / "tracking_cogol.safetensors"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"actor: {out / ACTOR_FILE}" in text and "max |onnxruntime - torch|" in text
    assert cogol(["eval", str(out), "--z", "3.0", "--episodes", "1"]) == 0  # an export evaluates as a checkpoint
    assert cogol(["export", str(ASSETS / "inventory_ewma.json"), "--out", str(tmp_path / "r")]) == 2
    assert "rule file has no network" in capsys.readouterr().err


def torch_blocker(folder: Path) -> str:
    """A PYTHONPATH entry under which `import torch` fails, as on a machine without torch."""
    (folder / "torch").mkdir(parents=True)
    (folder / "torch" / "__init__.py").write_text("raise ImportError('torch is not installed (blocked by a test)')\n")
    return str(folder)


def test_the_onnx_path_runs_without_torch(exports, tmp_path):
    """With torch unimportable: the backend loads and acts, the nodes' modules import and configure, and a
    .safetensors checkpoint is refused with what to do instead."""
    export = exports["tracking_cogol"].paths["actor"].parent
    code = f"""
import sys
import numpy as np
from cogol_ros.learn import backends
p = backends.load({str(export)!r}, threads=1)
b = p.update_belief([1.0, 0.0])
a = p.act_from(np.zeros(3), [1.0, 0.0], b)
assert p.backend == "onnx" and b.shape == (1, 4) and a.shape == (1, 1)
import policy_node.belief_node, policy_node.policy_node, policy_node.agent
from policy_node import load_policy
policy, lay = load_policy({str(export)!r}, "auto", needs=("encoder_step",))
try:
    backends.load({str(ASSETS / 'tracking_cogol.safetensors')!r})
except ValueError as e:
    print("refused:", e)
print("torch imported:", "torch" in sys.modules and getattr(sys.modules["torch"], "__file__", None))
"""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([torch_blocker(tmp_path / "block"), str(REPO)])}
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "refused:" in proc.stdout and "torch is not installed here" in proc.stdout
    assert "torch imported: False" in proc.stdout


def test_the_launch_file_and_cogol_up_take_an_export(exports):
    """`ros2 launch cogol_bringup cogol.launch.py agent:=DIR` and `cogol up DIR`: one description, the belief and
    policy nodes given the export (which their backend auto runs on onnxruntime)."""
    from cogol_bringup.stack import StackConfig, launch_config, processes

    folder = str(exports["tracking_cogol"].paths["actor"].parent)
    cfg = launch_config({"agent": folder, "z": "[3.0]"})
    assert cfg.env == "tracking" and cfg.uses_belief
    params = {p.name: p.parameters for p in processes(cfg)}
    assert params["belief_node"]["agent"] == folder and params["policy_node"]["agent"] == folder
    assert processes(cfg) == processes(StackConfig(folder, z=[3.0]))
    situational = str(exports["tracking_situational"].paths["actor"].parent)
    assert "belief_node" not in {p.name for p in processes(launch_config({"agent": situational}))}


def test_a_launcher_reads_a_description_without_onnxruntime_or_torch(exports, tmp_path):
    """What `cogol up` and the launch file read of an export or a checkpoint (env, layouts) comes from the files'
    metadata alone: the same description as onnxruntime's view of each graph and as the checkpoint's full load, in a
    process that imports neither runtime (the launcher's memory: onnxruntime alone is ~30 MB, torch hundreds)."""
    export = exports["tracking_cogol"].paths["actor"].parent
    code = f"""
import json, sys
from cogol_ros.learn.backends import read_meta
from cogol_ros.learn.onnx_policy import metadata_props
print(json.dumps({{"export": read_meta({str(export)!r}), "props": metadata_props({str(export / 'actor.onnx')!r}),
                  "checkpoint": read_meta({str(ASSETS / 'tracking_cogol.safetensors')!r}),
                  "imported": [m for m in ("onnxruntime", "onnx", "torch") if m in sys.modules]}}))
"""
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout)
    assert got["imported"] == []
    from cogol_ros.learn.onnx_policy import load_graphs, metadata_props

    sessions = load_graphs(export)
    assert got["props"] == dict(sessions["actor"][0].get_modelmeta().custom_metadata_map)
    assert got["export"] == sessions["actor"][1].meta == read_meta(export)
    assert got["checkpoint"] == ckpt.load(ASSETS / "tracking_cogol.safetensors", kind="policy")[1]
    bad = tmp_path / "actor.onnx"
    bad.write_bytes(b"\x0a\xff\xff\xff")  # field 1, its length a varint cut short
    with pytest.raises(ExportError, match="not a readable ONNX model"):
        metadata_props(bad)
