"""The relabel check (imagined c~ of relabelled tuples against the true test process), the VAE-only replica
of the trainer's VAE schedule, and the per-latent belief separation."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from cogol_ros import data
from lab.checks.belief_separation import belief_separation_of, belief_traces, separation
from lab.checks.relabel_check import relabel_check, train_vae
from cogol_ros.learn.vae import ContextVAE, VAEConfig

torch.set_num_threads(1)


def _fixed_step_vae(step: float, dc: int = 1) -> ContextVAE:
    """A VAE whose decoder imagines the raw step `step` on every channel whatever c and z (the last layer
    outputs mean 0 of the normalised residual and the smallest variance the soft clamp allows, std 0.018; the residual scale is 1, its mean `step`)."""
    vae = ContextVAE(VAEConfig(situation_dim=dc), seed=0)
    with torch.no_grad():
        last = vae.decoder[-1]
        last.weight.zero_()
        last.bias.copy_(torch.cat([torch.zeros(dc), torch.full((dc,), -30.0)]))
        vae.delta_mean.fill_(step)
        vae.normalizer_fitted.fill_(True)
    return vae


def test_relabel_check_compares_the_decoder_with_the_test_process():
    vae = _fixed_step_vae(0.4)
    offline = data.generate("cheetah-goal", "test", 3, seed=1)
    situations = data.generate("cheetah-goal", "train", 4, seed=2).sequences[:, :-1].reshape(-1, 1)
    out = relabel_check(vae, "cheetah-goal", offline.sequences, offline.z, situations, seed=0)
    assert sorted(out) == sorted(",".join(f"{v:g}" for v in z) for z in np.unique(offline.z, axis=0))
    for key, res in out.items():
        size, prob = (float(v) for v in key.split(","))
        assert res["imagined_step_mean"] == pytest.approx(0.4, abs=2e-3)  # decoder std exp(-8 / 2)
        assert res["imagined_forward_jumps"] == 1.0 and res["imagined_backward_jumps"] == 0.0
        # the true process from the same (training) c: a jump of `size` with probability `prob`
        n = len(situations)
        assert abs(res["true_forward_jumps"] - prob) < 4 * np.sqrt(prob * (1 - prob) / n)
        assert res["true_step_mean"] == pytest.approx(size * res["true_forward_jumps"], rel=1e-9)
        assert res["step_wasserstein"] > 0.1


def test_relabel_check_tracking_speed_and_bad_input():
    vae = _fixed_step_vae(0.0, dc=2)  # imagines no move: speed 0 at every z
    offline = data.generate("tracking", "test", 2, seed=3)
    situations = data.generate("tracking", "train", 2, seed=4).sequences[:, :-1].reshape(-1, 2)
    out = relabel_check(vae, "tracking", offline.sequences, offline.z, situations, seed=0)
    for key, res in out.items():
        assert res["imagined_speed_mean"] == pytest.approx(0.0, abs=0.03)  # noise 0.018 rad a step
        assert res["true_speed_mean"] == pytest.approx(float(key), abs=0.05)
    with pytest.raises(ValueError, match="situations"):
        relabel_check(vae, "tracking", offline.sequences, offline.z, situations[:, :1])
    with pytest.raises(ValueError, match="names no transition quantities"):  # the lost-sales model has no check
        relabel_check(vae, "lost_sales", offline.sequences, offline.z, situations)


def test_train_vae_follows_the_trainer_schedule():
    from cogol_ros.learn.trainer import TrainConfig

    cfg = TrainConfig(env="tracking", algo="cogol", total_steps=2 * 2 * 200, num_envs=2, vae_pretrain_steps=3,
                      vae_updates_per_episode=2, num_offline_per_z=2, max_vae_sequences=3,
                      vae=VAEConfig(situation_dim=2, hidden=8, batch_size=4))
    out = train_vae(cfg)
    assert out["updates"] == 3 + 2 * 2  # pretrain, then two rounds
    assert out["offline"].sequences.shape == (2 * 3, 200, 2)  # 2 per test z
    assert out["train_sequences"].shape == (3, 200, 2)  # 2 rounds of 2, capped at 3
    # without offline data the pool starts with generated training sequences (as the trainer's pretrain pool)
    out = train_vae(TrainConfig(**{**cfg.to_dict(), "algo": "cogol-no-offdyn"}))
    assert out["offline"] is None and out["train_sequences"].shape == (3, 200, 2)
    with pytest.raises(ValueError, match="no VAE"):
        train_vae(TrainConfig(env="tracking", algo="situational"))


def test_separation_per_latent_on_known_beliefs():
    rng = np.random.default_rng(0)

    def pattern(centre):  # latent 0 carries the pattern, latent 1 is noise around 0
        final = np.stack([centre + 0.1 * rng.standard_normal(20), rng.standard_normal(20)], 1)
        return {"mean": np.zeros((5, 2)), "variance": np.full((5, 2), 0.5), "spread": np.ones((5, 2)),
                "final_means": final}

    traces = {"a": pattern(-2.0), "b": pattern(-1.0), "c": pattern(1.0), "d": pattern(2.0)}
    splits = {"a": "train", "b": "train", "c": "test", "d": "test"}
    sep = separation(traces, splits)
    assert sep["between_over_within_train"][0] == pytest.approx(0.25 / 0.01, rel=0.5)
    assert sep["between_over_within_train"][1] < 0.5 and sep["between_over_within_all"][0] > 100
    assert sep["train_test_gap_over_spread"][0] > 10 and sep["train_test_gap_over_spread"][1] < 1
    assert sep["final_variance"] == {"train": [0.5, 0.5], "test": [0.5, 0.5]}
    with pytest.raises(ValueError, match="training and test"):
        separation({"a": traces["a"], "b": traces["b"]}, {"a": "train", "b": "train"})


def test_belief_traces_and_separation_of_an_env():
    vae = ContextVAE(VAEConfig(situation_dim=1, hidden=8), seed=0)
    seqs = data.generate("cheetah-goal", "train", 3, 20, seed=0).sequences
    tr = belief_traces(vae, seqs)
    assert tr["mean"].shape == (20, 2) and tr["variance"].shape == (20, 2) and tr["final_means"].shape == (12, 2)
    np.testing.assert_allclose(tr["final_means"].mean(0), tr["mean"][-1], rtol=1e-6, atol=1e-7)
    out = belief_separation_of(vae, "cheetah-goal", per_z=3)
    assert set(out["splits"].values()) == {"train", "test"} and len(out["traces"]) == 8
    assert len(out["separation"]["between_over_within_all"]) == 2


def test_offline_fit_is_the_per_sequence_distance_to_what_each_sequence_did():
    from lab.checks.relabel_check import offline_fit

    vae = _fixed_step_vae(0.4)  # imagines a step of 0.4 m every time
    seqs = data.generate("cheetah-goal", "test", 4, seed=5)
    out = offline_fit(vae, "cheetah-goal", seqs.sequences)
    # W1 between a point mass at 0.4 and a sequence's steps (0, or its jump size delta) is the mean |0.4 - step|
    # (the decoder's std 0.018 moves it by less than that)
    steps = np.diff(seqs.sequences[..., 0], axis=1)
    want = np.mean(np.abs(0.4 - steps).mean(1))
    assert out["step_wasserstein"] == pytest.approx(want, abs=0.01) and out["score"] == out["step_wasserstein"]
    with pytest.raises(ValueError, match="sequences"):
        offline_fit(vae, "cheetah-goal", seqs.sequences[:, :1])


def test_lost_sales_sequences_are_inventory_situations_of_their_family():
    from lab.checks.belief_separation import lost_sales_separation, lost_sales_sequences

    seqs = lost_sales_sequences("geometric-10", 64, 100, seed=0)
    assert seqs.shape == (64, 100, 3) and np.all(seqs[..., 0] == np.rint(seqs[..., 0])) and seqs[..., 0].min() >= 0
    assert seqs[..., 0].mean() == pytest.approx(10.0, rel=0.1) and seqs[..., 0].var() == pytest.approx(110, rel=0.2)
    cyc = lost_sales_sequences("poisson-weekly-cycle", 256, 14, seed=1)[..., 0]
    assert cyc[:, 0].mean() == pytest.approx(6.0, rel=0.1) and cyc[:, 6].mean() == pytest.approx(14.0, rel=0.1)
    angle = np.arctan2(seqs[..., 2], seqs[..., 1])
    np.testing.assert_allclose(np.diff(np.unwrap(angle, axis=1), axis=1), 2 * np.pi / 364, atol=1e-9)
    out = lost_sales_separation(ContextVAE(VAEConfig(situation_dim=3, hidden=8), seed=0), per_z=3)
    assert sorted(k for k, s in out["splits"].items() if s == "test") == sorted(
        ["poisson-10", "geometric-10", "negative-binomial-10-k2", "poisson-weekly-cycle"])
    with pytest.raises(ValueError, match="one-SKU"):
        lost_sales_separation(ContextVAE(VAEConfig(situation_dim=5, hidden=8), seed=0))


def test_belief_separation_takes_the_kl_weight_the_protocol_trains_with(monkeypatch):
    import importlib.util
    from pathlib import Path

    from lab.reproduce.tuning import chosen_kl
    from lab.reproduce.tracking import CONFIRMATORY_KL

    spec = importlib.util.spec_from_file_location("belief_separation_script", Path(__file__).resolve().parents[1] /
                                                  "lab" / "scripts" / "belief_separation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.protocol_kl("tracking", "confirmatory") == {"kl_weight": chosen_kl(CONFIRMATORY_KL)}
    assert mod.protocol_kl("tracking", "10-seeds") == {}  # its own weight stands
    from lab.reproduce import tuning

    def unfinished(choice):
        raise ValueError(f"kl_choice {choice!r}: not complete")

    monkeypatch.setattr(tuning, "chosen_kl", unfinished)  # a sweep still running: say what to give instead
    with pytest.raises(SystemExit, match="kl_weight=W"):
        mod.protocol_kl("inventory", "6-confirmatory")


def test_a_sweep_keeps_the_finished_rows_of_its_earlier_run_and_refuses_another_sweeps_file(tmp_path):
    """lab/scripts/relabel_check.py resumes: the rows a cut-off sweep wrote are kept, so a re-run trains only the rest."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "lab" / "scripts" / "relabel_check.py"
    spec = importlib.util.spec_from_file_location("relabel_check_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    out = tmp_path / "rc.json"
    assert script.kept_rows(out, "cheetah-goal", "confirmatory", "cogol") == []
    rows = [{"variant": "vae.kl_weight=1", "seed": 0}, {"variant": "vae.kl_weight=0.1", "seed": 2}]
    out.write_text(json.dumps({"env": "cheetah-goal", "protocol": "confirmatory", "algo": "cogol", "rows": rows}))
    assert script.kept_rows(out, "cheetah-goal", "confirmatory", "cogol") == rows
    with pytest.raises(SystemExit, match="pick another --out"):
        script.kept_rows(out, "tracking", "confirmatory", "cogol")


def test_belief_separation_keeps_each_trained_seed_and_resumes_after_it(monkeypatch, tmp_path):
    """lab/scripts/belief_separation.py --env: a seed's row is written when its VAE is trained, so a cut-off run trains
    only the seeds still missing; a row of another measurement in the same folder is refused."""
    import argparse
    import importlib.util
    from pathlib import Path

    from lab.checks import relabel_check
    from cogol_ros.envs import get_spec

    spec = importlib.util.spec_from_file_location("belief_separation_script", Path(__file__).resolve().parents[1] /
                                                  "lab" / "scripts" / "belief_separation.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    trained = []

    def tiny_vae(cfg, seed=None):
        trained.append(cfg.seed)
        return {"vae": ContextVAE(VAEConfig(situation_dim=get_spec("tracking").situation_dim, hidden=8),
                                  seed=cfg.seed)}

    monkeypatch.setattr(relabel_check, "train_vae", tiny_vae)
    args = dict(env="tracking", policy=[], protocol="10-seeds", algo="cogol", seeds="0,1", vae=[], per_z=2,
                seed=5, lost_sales=False, out=str(tmp_path))
    first = mod.per_latent(argparse.Namespace(**args))
    assert trained == [0, 1] and sorted(p.name for p in (tmp_path / "rows").iterdir()) == ["seed0.json", "seed1.json"]
    (tmp_path / "rows" / "seed1.json").unlink()  # cut off before seed 1 was kept
    again = mod.per_latent(argparse.Namespace(**args))
    assert trained == [0, 1, 1]  # seed 0 read back, not trained again
    assert again["separation"] == first["separation"]
    with pytest.raises(SystemExit, match="another measurement"):
        mod.per_latent(argparse.Namespace(**{**args, "per_z": 3}))
