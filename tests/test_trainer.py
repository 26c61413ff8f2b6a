"""The COGOL trainer and its variants: tiny runs of the real code paths, resume, relabelling, Policy."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from cogol_ros.learn import checkpoint
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.policy import Policy
from cogol_ros.learn.sac import SACConfig
from cogol_ros.learn.agent_input import ALGORITHMS, AgentInput
from cogol_ros.learn.trainer import ALGOS, TrainConfig, Trainer


def tiny(algo: str, **kw) -> TrainConfig:
    base = dict(env="tracking", algo=algo, total_steps=800, num_envs=2, learning_starts=200, vae_pretrain_steps=10,
                vae_updates_per_episode=2, num_offline_per_z=2, checkpoint_every_episodes=1,
                sac=SACConfig(hidden=(16, 16), batch_size=16))
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algo_trains_and_deploys(algo, tmp_path):
    trainer = Trainer(tiny(algo), tmp_path)
    path = trainer.run(progress=False, tensorboard=False)
    assert trainer.steps == 800 and trainer.episodes == 2
    policy = Policy.load(path)
    assert policy.input == trainer.input and policy.meta["obs_layout"] == trainer.input.names
    assert policy.input.part_names == ALGORITHMS[algo].parts
    assert policy.uses_belief == (algo in ("cogol", "cogol-no-offdyn"))
    # deployment holds the actor only: the policy file has no critic, target critic or optimiser state
    tensors, _ = checkpoint.load(path, kind="policy")
    assert not any(k.startswith(("actor.critic", "sac.", "optim")) or "critic" in k for k in tensors)
    assert not hasattr(policy, "agent") and not any("critic" in n for n, _ in policy.actor.named_parameters())
    res = evaluate_policy(policy, "tracking", [[1.5]], episodes=2, seed=0)
    assert np.isfinite(res["pooled"]["mean"]) and len(res["per_z"][0]["returns"]) == 2
    assert (tmp_path / "train.json").exists()


def test_off_dynamics_stores_each_tuple_twice(tmp_path):
    cogol = Trainer(tiny("cogol", total_steps=400), tmp_path / "a")
    cogol.run(progress=False, tensorboard=False)
    plain = Trainer(tiny("cogol-no-offdyn", total_steps=400), tmp_path / "b")
    plain.run(progress=False, tensorboard=False)
    assert len(cogol.runs[0].buffer) == 2 * len(plain.runs[0].buffer) == 800
    # the relabelled copies carry a test belief, the same one in obs and next obs, and the same action
    lay = cogol.input
    ds, dc = lay.part("state").stop, lay.part("situation").dim
    assert lay.part("situation").slice == slice(ds, ds + dc) and lay.part("belief").start == ds + dc
    buf = cogol.runs[0].buffer.state_dict()
    # rows come in blocks of num_envs=2: collected, relabelled, collected, ...
    rows = np.arange(800).reshape(-1, 2, 2)
    collected, relabelled = rows[:, 0].ravel(), rows[:, 1].ravel()
    obs, nxt = buf["obs"][relabelled], buf["next_obs"][relabelled]
    np.testing.assert_array_equal(obs[:, ds + dc:], nxt[:, ds + dc:])
    np.testing.assert_array_equal(buf["action"][collected], buf["action"][relabelled])
    np.testing.assert_array_equal(obs[:, :ds + dc], buf["obs"][collected, :ds + dc])
    np.testing.assert_array_equal(nxt[:, :ds], buf["next_obs"][collected, :ds])  # s' is kept, c' is re-imagined
    assert not np.array_equal(nxt[:, ds:ds + dc], buf["next_obs"][collected, ds:ds + dc])


def test_layouts():
    from cogol_ros.envs import get_spec

    spec = get_spec("tracking")
    situational = AgentInput.for_spec("situational", spec)
    assert situational.names == ["s.robot_cos", "s.robot_sin", "s.robot_vel", "c.target_cos", "c.target_sin"]
    cogol = AgentInput.for_spec("cogol", spec, 4)
    assert cogol.names[-4:] == ["b.mean0", "b.mean1", "b.var0", "b.var1"] and cogol.part("belief").slice == slice(5, 9)
    oracle = AgentInput.for_spec("oracle", spec)
    assert oracle.names[-1] == "z.target_speed" and not oracle.deployable and oracle.topics == ("state", "situation")
    assert AgentInput.from_dict(cogol.to_dict()) == cogol
    x = cogol.assemble({"state": np.zeros((2, 3)), "situation": np.ones((2, 2)), "belief": np.full((2, 4), 2.0)})
    np.testing.assert_array_equal(cogol.split(x)["situation"], np.ones((2, 2)))
    np.testing.assert_array_equal(cogol.replace(x, belief=np.zeros((2, 4)))[:, 5:], np.zeros((2, 4)))
    with pytest.raises(ValueError, match="belief"):
        cogol.assemble({"state": np.zeros((2, 3)), "situation": np.ones((2, 2))})
    with pytest.raises(ValueError, match="situation must have 2 channels"):
        cogol.assemble({"state": np.zeros((2, 3)), "situation": np.ones((2, 3)), "belief": np.zeros((2, 4))})
    with pytest.raises(ValueError, match="takes"):  # a saved layout must match its algorithm's table entry
        AgentInput.from_dict(dict(situational.to_dict(), algo="cogol"))
    with pytest.raises(ValueError, match="unknown algo 'ppo'"):
        TrainConfig(algo="ppo")


def _policy_tensors(path):
    tensors, _ = checkpoint.load(path, kind="policy")
    return tensors


def test_resume_continues_exactly(tmp_path):
    whole = Trainer(tiny("cogol", total_steps=1200), tmp_path / "whole")
    whole.run(progress=False, tensorboard=False)
    part = Trainer(tiny("cogol", total_steps=1200), tmp_path / "part")
    part.run(progress=False, tensorboard=False, stop_after_episodes=1)
    assert part.steps == 400
    first = part.train_seconds
    resumed = Trainer.resume(tmp_path / "part")
    assert resumed.steps == 400 and resumed.episodes == 1
    # the segment's time up to its last checkpoint travels with the resume file (what a kill would leave)
    assert 0 < resumed.train_seconds <= first
    resumed.run(progress=False, tensorboard=False)
    # the run's time counts every segment, not only the last one
    saved = json.loads((tmp_path / "part/train.json").read_text())["train_seconds"]
    assert saved == resumed.train_seconds > first
    a, b = _policy_tensors(tmp_path / "whole/policy.safetensors"), _policy_tensors(tmp_path / "part/policy.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


@pytest.mark.timeout(900)
def test_cli_run_killed_at_any_moment_resumes(tmp_path):
    """SIGKILL during training; `cogol train --resume` finishes from the last checkpoint, and the result
    equals an uninterrupted run of the same seed."""
    args = [sys.executable, "-m", "cogol_ros.cli", "train", "--env", "tracking", "--algo", "situational", "--steps", "1200",
            "--num-envs", "2", "--learning-starts", "200", "--quiet", "--no-tensorboard", "--hidden", "16,16",
            "--batch-size", "16", "--checkpoint-every", "1"]
    whole = subprocess.run(args + ["--out", str(tmp_path / "whole")], capture_output=True, text=True, timeout=400)
    assert whole.returncode == 0, whole.stderr
    proc = subprocess.Popen(args + ["--out", str(tmp_path / "killed")])
    resume = tmp_path / "killed/resume.safetensors"
    deadline = time.time() + 400
    while not resume.exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert resume.exists()
    again = subprocess.run(args + ["--out", str(tmp_path / "killed"), "--resume"], capture_output=True, text=True,
                           timeout=400)
    assert again.returncode == 0, again.stderr
    a, b = _policy_tensors(tmp_path / "whole/policy.safetensors"), _policy_tensors(tmp_path / "killed/policy.safetensors")
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_policy_step_equals_belief_then_act(tmp_path):
    path = Trainer(tiny("cogol", total_steps=400), tmp_path).run(progress=False, tensorboard=False)
    p1, p2 = Policy.load(path), Policy.load(path)
    rng = np.random.default_rng(0)
    for _ in range(5):
        s, c = rng.normal(size=(1, 3)), rng.normal(size=(1, 2))
        a1 = p1.step(s, c)
        b = p2.update_belief(c)
        np.testing.assert_array_equal(a1, p2.act_from(s, c, b))
    with pytest.raises(ValueError, match="NaN"):
        p1.step(np.full((1, 3), np.nan), c)
    with pytest.raises(ValueError, match="channels"):
        p1.step(np.zeros((1, 4)), c)


def test_checkpoint_rejections(tmp_path):
    path = Trainer(tiny("situational", total_steps=400), tmp_path).run(progress=False, tensorboard=False)
    raw = Path(path).read_bytes()
    bad = tmp_path / "truncated.safetensors"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated"):
        Policy.load(bad)
    with pytest.raises(checkpoint.CheckpointError, match="resume"):
        checkpoint.load(tmp_path / "resume.safetensors", kind="policy")
    tensors, meta = checkpoint.load(path, kind="policy")
    extra = dict(tensors, **{"actor.actor.net.0.weight": torch.zeros(3, 3)})
    checkpoint.save(tmp_path / "extra.safetensors", extra, meta, kind="policy")
    with pytest.raises(checkpoint.CheckpointError, match="unexpected.*actor.net.0.weight"):
        Policy.load(tmp_path / "extra.safetensors")
    weight = next(k for k in tensors if k.startswith("actor.actor.") and k.endswith("weight"))
    misshapen = dict(tensors, **{weight: torch.zeros(tensors[weight].shape[0] + 1, tensors[weight].shape[1])})
    checkpoint.save(tmp_path / "misshapen.safetensors", misshapen, meta, kind="policy")
    with pytest.raises(checkpoint.CheckpointError, match=f"tensor '{weight[6:]}' has shape"):
        Policy.load(tmp_path / "misshapen.safetensors")
    tensors, meta = checkpoint.load(path, kind="policy")
    first = next(k for k, v in tensors.items() if v.is_floating_point())
    tensors[first] = tensors[first].clone().fill_(float("nan"))
    checkpoint.save(tmp_path / "nan.safetensors", tensors, meta, kind="policy")
    with pytest.raises(checkpoint.CheckpointError, match="NaN"):
        Policy.load(tmp_path / "nan.safetensors")
    from safetensors.torch import save_file

    save_file({"x": torch.zeros(1)}, str(tmp_path / "foreign.safetensors"), metadata={"format": checkpoint.FORMAT,
                                                                                    "format_version": "99"})
    with pytest.raises(checkpoint.CheckpointError, match="version"):
        Policy.load(tmp_path / "foreign.safetensors")
    with pytest.raises(checkpoint.CheckpointError, match="no such"):
        Policy.load(tmp_path / "missing.safetensors")


def test_atomic_write_keeps_old_file_on_failure(tmp_path, monkeypatch):
    target = tmp_path / "c.safetensors"
    checkpoint.save(target, {"x": torch.ones(2)}, {"a": 1}, kind="policy")
    before = target.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        checkpoint.save(target, {"x": torch.zeros(2)}, {"a": 2}, kind="policy")
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.safetensors"]


def test_no_pickle_anywhere():
    """torch.load / pickle of files would be a code-execution hole: the package never uses them."""
    root = Path(__file__).resolve().parents[1]
    for pkg in ("cogol_ros", "sim_node", "policy_node", "msgs_doc", "node_runtime"):
        for f in (root / pkg).rglob("*.py"):
            text = f.read_text()
            assert "torch.load(" not in text and "import pickle" not in text and "allow_pickle=True" not in text, f


def test_deploy_actor_acts_as_the_training_agent_did(tmp_path):
    """A policy file written before the layout was saved (the whole SAC state under "sac.") loads into the
    deploy-only actor, its critics unread, and acts as the full SAC agent restored from it; the trainer's
    own agent acts as the policy file it writes, whose actor tensors are the agent's."""
    from cogol_ros.learn.sac import SAC

    # the legacy layout (the shipped checkpoints had it until they were retrained): the whole SAC state
    # under "sac.", the metadata without the agent_input layout
    old = Trainer(tiny("situational", total_steps=400), tmp_path / "old")
    old.run(progress=False, tensorboard=False)
    asset = tmp_path / "legacy.safetensors"
    (state,) = old.agent.state_dicts()
    checkpoint.save(asset, {f"sac.{k}": v for k, v in state.items()}, old.policy_meta(), kind="policy")
    tensors, meta = checkpoint.load(asset, kind="policy")
    assert "agent_input" not in meta and any(k.startswith("sac.critic.") for k in tensors)
    policy = Policy.load(asset)
    agent = SAC(len(meta["obs_layout"]), len(meta["action_names"]), np.asarray(meta["action_low"]),
                np.asarray(meta["action_high"]), SACConfig(**meta["config"]["sac"]))
    agent.load_state_dicts([{k[4:]: v for k, v in tensors.items() if k.startswith("sac.")}])
    x = np.random.default_rng(0).normal(size=(64, 5))
    np.testing.assert_allclose(policy.act_from(x[:, :3], x[:, 3:]), agent.act(x, deterministic=True),
                               rtol=1e-6, atol=1e-6)
    # and the trainer's own agent equals the policy file it writes
    trainer = Trainer(tiny("cogol", total_steps=400), tmp_path / "new")
    path = trainer.run(progress=False, tensorboard=False)
    written, _ = checkpoint.load(path, kind="policy")
    for k, v in trainer.agent.deploy_state_dict(0).items():
        assert torch.equal(written[f"actor.{k}"], v), k
    fresh = Policy.load(path, num_streams=8)
    s, c = x[:8, :3], x[:8, 3:]
    b = fresh.update_belief(c)
    np.testing.assert_allclose(fresh.act_from(s, c, b), trainer.agent.act(np.concatenate([s, c, b], 1),
                                                                           deterministic=True), rtol=1e-6, atol=1e-6)


def test_normalizer_warmup_off_skips_the_random_steps(tmp_path):
    """normalizer_warmup=False: the random warm-up steps leave the observation normaliser alone; the steps
    the agent acts in update it. The default (True) counts every step's inputs."""
    off = Trainer(tiny("situational", total_steps=800, learning_starts=400, normalizer_warmup=False), tmp_path / "off")
    off.run(progress=False, tensorboard=False, stop_after_episodes=1)
    assert off.steps == 400 and float(off.agent.obs_norms[0].count) == 0.0
    off.run(progress=False, tensorboard=False)
    assert float(off.agent.obs_norms[0].count) == 400.0  # the second episode's 200 steps x 2 envs
    on = Trainer(tiny("situational", total_steps=800, learning_starts=400), tmp_path / "on")
    on.run(progress=False, tensorboard=False)
    assert float(on.agent.obs_norms[0].count) == 800.0
    # the buffers agree on the warm-up (same random actions), and the normalisers differ
    np.testing.assert_array_equal(off.runs[0].buffer.state_dict()["obs"][:400],
                                  on.runs[0].buffer.state_dict()["obs"][:400])
    assert not torch.equal(off.agent.obs_norms[0].mean, on.agent.obs_norms[0].mean)


def test_a_validation_run_trains_on_its_z_set_and_takes_its_offline_data_from_the_held_out_one(tmp_path):
    """TrainConfig.z_set / offline_z_set (lab/scripts/tracking_check.py --holdout): the envs draw only the named
    training z, COGOL's generated offline sequences come from the held-out set; an unknown name is refused."""
    cfg = TrainConfig(env="tracking", algo="cogol", total_steps=10, num_envs=8, z_set="train_inner",
                      offline_z_set="val_extrap", num_offline_per_z=2, vae_pretrain_steps=0)
    (run,) = Trainer(cfg, tmp_path / "run").runs
    _, info = run.env.reset(seed=0)
    assert set(info["z"][:, 0]) <= {0.5, 1.0, 2.0}
    assert run.offline.z[:, 0].tolist() == [2.5, 2.5]
    (other,) = Trainer(TrainConfig(env="tracking", algo="cogol", total_steps=10, num_offline_per_z=1,
                                   vae_pretrain_steps=0), tmp_path / "b").runs
    assert other.offline.z[:, 0].tolist() == [1.5, 3.0, 3.5]
    with pytest.raises(ValueError, match="z_set 'nope': tracking has the z sets"):
        TrainConfig(env="tracking", z_set="nope")
