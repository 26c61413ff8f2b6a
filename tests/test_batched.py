"""Seeds trained together as one run (`Trainer` with several seeds): each seed is still its solo run (the
same `Trainer` with that seed alone, S = 1).

Exact where the run draws the same random numbers in the same order as the solo run and does no arithmetic of
its own (warm-up: env trajectories, replay contents, VAE); within a stated float tolerance where the bigger
kernels may round differently (parameters after K updates)."""
import json

import numpy as np
import pytest
import torch

from cogol_ros.learn import checkpoint
from cogol_ros.learn.policy import Policy
from cogol_ros.learn.sac import SACConfig
from cogol_ros.learn.trainer import TrainConfig, Trainer, parse_seeds, train


def tiny(algo: str, **kw) -> TrainConfig:
    base = dict(env="tracking", algo=algo, total_steps=800, num_envs=2, learning_starts=200, vae_pretrain_steps=5,
                vae_updates_per_episode=2, num_offline_per_z=2, checkpoint_every_episodes=1,
                sac=SACConfig(hidden=(16, 16), batch_size=16))
    base.update(kw)
    return TrainConfig(**base)


def alone(cfg: TrainConfig, seed: int, folder) -> Trainer:
    return Trainer(TrainConfig.from_dict(dict(cfg.to_dict(), seed=seed)), folder)


@pytest.mark.parametrize("algo", ["situational", "cogol"])
def test_warm_up_equals_solo_runs(algo, tmp_path):
    """During warm-up (random actions, no SAC update) every seed's env trajectories, actions and rewards
    equal its solo run's bit for bit. Without a VAE so do the observations and the normaliser. With one,
    the seeds' VAEs are trained as one model, whose sums round differently: the VAE weights, and through
    them the beliefs and relabelled situations in the replay, agree within 1e-5."""
    cfg = tiny(algo, total_steps=400, learning_starts=400)
    seeds = [3, 0, 7]
    st = Trainer(cfg, [tmp_path / f"b{s}" for s in seeds], seeds=seeds)
    st.run(progress=False, tensorboard=False)
    for i, (seed, run) in enumerate(zip(seeds, st.runs)):
        solo = alone(cfg, seed, tmp_path / f"s{seed}")
        solo.run(progress=False, tensorboard=False)
        (mine,) = solo.runs
        a, b = mine.buffer.state_dict(), run.buffer.state_dict()
        assert len(a["obs"]) == (800 if algo == "cogol" else 400)
        for key in a:
            if algo == "cogol" and key in ("obs", "next_obs"):
                np.testing.assert_allclose(a[key], b[key], rtol=1e-5, atol=1e-5, err_msg=f"seed {seed} {key}")
            else:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"seed {seed} {key}")
        for key, v in solo.agent.obs_norms[0].state_dict().items():
            if algo == "cogol":
                torch.testing.assert_close(v, st.agent.obs_norms[i].state_dict()[key], rtol=1e-5, atol=1e-5)
            else:
                assert torch.equal(v, st.agent.obs_norms[i].state_dict()[key])
        if algo == "cogol":
            for key, v in mine.vae.state_dict().items():
                torch.testing.assert_close(v, run.vae.state_dict()[key], rtol=1e-5, atol=1e-5, msg=key)
            assert st.vae_trainer.num_updates == solo.vae_trainer.num_updates > 0
        assert mine.history[0]["return"] == run.history[0]["return"]
    b0, b1 = st.runs[0].buffer.state_dict(), st.runs[1].buffer.state_dict()
    assert not np.array_equal(b0["obs"], b1["obs"])  # independent seeds, independent data


def test_training_equals_solo_runs_within_tolerance(tmp_path):
    """After K updates (301 updates) each seed's parameters equal its solo run's within the float
    tolerance, its checkpoint files have the solo run's format, and a solo run resumes from its folder."""
    cfg = tiny("situational")
    seeds = [0, 1]
    paths = train(cfg, [tmp_path / f"b{s}" for s in seeds], seeds, progress=False, tensorboard=False)
    for seed, path in zip(seeds, paths):
        solo_dir = tmp_path / f"s{seed}"
        solo_path = alone(cfg, seed, solo_dir).run(progress=False, tensorboard=False)
        a, ma = checkpoint.load(solo_path, kind="policy")
        b, mb = checkpoint.load(path, kind="policy")
        assert a.keys() == b.keys() and ma.keys() == mb.keys()
        for key in a:
            torch.testing.assert_close(b[key], a[key], rtol=1e-4, atol=1e-5, msg=key)
        ra, _ = checkpoint.load_resume(solo_dir / "resume.safetensors")
        rb, meta_b = checkpoint.load_resume(path.parent / "resume.safetensors")
        assert {g: sorted(v) for g, v in ra.items()} == {g: sorted(v) for g, v in rb.items()}
        assert int(rb["sac"]["num_updates"]) == int(ra["sac"]["num_updates"]) == 301  # one per learn call, steps 200, 202, ..., 800
        ja, jb = (json.loads((d / "train.json").read_text()) for d in (solo_dir, path.parent))
        assert ja["config"] == jb["config"] and [h["step"] for h in ja["history"]] == [h["step"] for h in jb["history"]]
        assert meta_b["config"]["seed"] == seed
        Policy.load(path)
    # one seed of a run of two resumes alone from its folder (the files are a solo run's)
    more = Trainer.resume(tmp_path / "b1")
    assert more.steps == 800 and more.agent.num_updates == 301 and more.cfg.seed == 1


def test_a_run_killed_and_resumed_continues_exactly(tmp_path):
    """A run of two seeds resumed from its checkpoints ends exactly where the uninterrupted run does, also
    after a kill inside the checkpoint writing: the seeds' resume files are made consistent (one common step)."""
    import shutil

    cfg = tiny("cogol", total_steps=1200)
    seeds = [0, 1]
    dirs = lambda name: [tmp_path / f"{name}{s}" for s in seeds]
    Trainer(cfg, dirs("w"), seeds).run(progress=False, tensorboard=False)
    Trainer(cfg, dirs("p"), seeds).run(progress=False, tensorboard=False, stop_after_episodes=1)
    for src, dst in zip(dirs("p"), dirs("q")):
        shutil.copytree(src, dst)  # the checkpoints at step 400
    for src, dst in zip(dirs("p"), dirs("r")):
        shutil.copytree(src, dst)
    Trainer.resume(dirs("p")).run(progress=False, tensorboard=False, stop_after_episodes=1)  # step 800
    p0, p1 = dirs("p")
    q0, q1 = dirs("q")
    r0, r1 = dirs("r")
    # killed while renaming: seed 0 renamed its step-800 file, seed 1 still has it as NEXT_RESUME
    shutil.copy(p0 / "resume.safetensors", q0 / "resume.safetensors")
    shutil.copy(p1 / "resume.safetensors", q1 / checkpoint.NEXT_RESUME)
    # killed while writing: seed 0's step-800 file is written, seed 1's is not
    shutil.copy(p0 / "resume.safetensors", r0 / checkpoint.NEXT_RESUME)
    assert checkpoint.consistent_resume_files(dirs("q")) == 800 and not (q1 / checkpoint.NEXT_RESUME).exists()
    assert checkpoint.consistent_resume_files(dirs("r")) == 400 and not (r0 / checkpoint.NEXT_RESUME).exists()
    for name in ("p", "q", "r"):
        train(cfg, dirs(name), seeds, resume=True, progress=False, tensorboard=False)
        for w, d in zip(dirs("w"), dirs(name)):
            a, _ = checkpoint.load(w / "policy.safetensors", kind="policy")
            b, _ = checkpoint.load(d / "policy.safetensors", kind="policy")
            for key in a:
                torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=f"{d.name} {key}")
    (tmp_path / "r1" / "resume.safetensors").unlink()
    with pytest.raises(ValueError, match="only some"):
        train(cfg, dirs("r"), seeds, resume=True, progress=False, tensorboard=False)
    with pytest.raises(ValueError, match=r"are seeds \[0, 1\], not \[0, 2\]"):
        train(cfg, dirs("p"), [0, 2], resume=True, progress=False, tensorboard=False)
    groups, meta = checkpoint.load_resume(p1 / "resume.safetensors")  # seed 1's file, another config
    checkpoint.save_resume(tmp_path / "x1" / "resume.safetensors", groups,
                           dict(meta, config=dict(meta["config"], learning_starts=300)))
    with pytest.raises(checkpoint.CheckpointError, match="differ in the seed only"):
        Trainer.resume([p0, tmp_path / "x1"])


def test_seed_lists_and_folders(tmp_path):
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-2,7") == [0, 1, 2, 7] and parse_seeds("3") == [3]
    for bad in ("", "a-b", "1,1", "2-1x"):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)
    cfg = tiny("situational", total_steps=10)
    with pytest.raises(ValueError, match="one folder each"):
        Trainer(cfg, [tmp_path / "a"], seeds=[0, 1])
    with pytest.raises(ValueError, match="distinct seeds"):
        Trainer(cfg, [tmp_path / "a", tmp_path / "b"], seeds=[1, 1])
    t = Trainer(cfg, [tmp_path / "a"], seeds=[4])  # a list of folders: run() gives a list back
    assert t.cfg.seed == 4 and t.run(progress=False, tensorboard=False) == [tmp_path / "a" / "policy.safetensors"]


def test_cli_trains_seeds_into_one_folder_each(tmp_path):
    from cogol_ros import cli

    args = ["train", "--env", "tracking", "--algo", "situational", "--steps", "400", "--num-envs", "2",
            "--learning-starts", "200", "--hidden", "8,8", "--batch-size", "8", "--quiet", "--no-tensorboard",
            "--threads", "1", "--seeds", "2-3", "--out", str(tmp_path)]
    assert cli.main(args) == 0
    for s in (2, 3):
        saved = json.loads((tmp_path / f"s{s}/train.json").read_text())
        assert saved["config"]["seed"] == s and saved["history"][-1]["step"] == 400
        assert Policy.load(tmp_path / f"s{s}/policy.safetensors").meta["config"]["seed"] == s
    assert cli.main(args[:-4] + ["--seeds", "1,1", "--out", str(tmp_path / "x")]) == 2  # a clear error


def test_reproduce_jobs_group_an_algorithms_seeds():
    from lab.reproduce.runs import Protocol, seed_groups

    assert seed_groups(Protocol()) == [(0, 1, 2, 3, 4)]  # 4 algos keep 2 workers busy
    assert seed_groups(Protocol(algos=("cogol",), workers=2)) == [(0, 1), (2, 3, 4)]
    assert seed_groups(Protocol(algos=("cogol",), workers=8)) == [(0,), (1,), (2,), (3,), (4,)]
    assert seed_groups(Protocol(batch_seeds=False, seeds=(3, 4))) == [(3,), (4,)]
    ten = tuple(range(10))  # a cap on a job's seeds: contiguous groups of at most that many
    assert seed_groups(Protocol(seeds=ten, algos=("a", "b", "c"), seeds_per_job=5)) == [ten[:5], ten[5:]]
    assert seed_groups(Protocol(seeds=ten, algos=("a", "b", "c"), seeds_per_job=4)) == [ten[:3], ten[3:6], ten[6:]]
    wide = seed_groups(Protocol(seeds=ten, algos=("a",), workers=8, seeds_per_job=5))  # the workers' split is finer
    assert len(wide) == 8 and sum(wide, ()) == ten
