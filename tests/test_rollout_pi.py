"""The rollout policy-improvement learner under the belief (lab.rollout_pi): snapshots continue as the
originals, candidates are scored on common random numbers, the labels improve on the teacher, and a tiny run
trains, resumes and acts through the benchmark's evaluation."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cogol_ros.envs.lost_sales_env import draw
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.inventory.lost_sales_benchmark import instance
from lab.rollout_pi import (RolloutPIConfig, RolloutPolicy, Streams, Teacher, collect,
                                        score_candidates, train_rollout_pi)
from cogol_ros.learn.vae import ContextVAE, VAEConfig
from lab.reproduce.lost_sales_learned import run_policy

TINY = dict(iterations=2, envs=8, episode_length=30, states_per_iteration=24, chunk=8, window=5, rollouts=2,
            horizon=6, hidden=(16,), epochs=2, batch_size=8, vae={"decoder_target": "level", "hidden": 8},
            vae_sequences=8, vae_length=10, vae_steps=2)


def _vae():
    return ContextVAE(VAEConfig(situation_dim=4, hidden=8), seed=0).eval()


def _streams(n=6, seed=0):
    drawn = ProblemDistribution().sample(n, np.random.default_rng(seed))
    return Streams(drawn["z"], drawn["lead_time"], drawn["penalty"], drawn["holding"], 10, _vae())


def test_a_snapshot_continues_exactly_as_the_streams_it_was_taken_from():
    st = _streams()
    teacher = Teacher(1.0)
    rng = np.random.default_rng(1)
    for _ in range(15):
        st.observe()
        st.step(teacher.orders(st), draw(st.z, st.t, rng))
    snap = st.take(np.arange(st.n), 3)
    assert snap.n == 18
    d = [draw(st.z, st.t + h, np.random.default_rng(h)) for h in range(10)]
    a_cost, b_cost = [], []
    for h in range(10):
        st.observe()
        snap.observe()
        np.testing.assert_allclose(np.repeat(st.belief, 3, axis=0), snap.belief, atol=1e-5)  # batch rounding
        a_cost.append(st.step(teacher.orders(st), d[h]))
        b_cost.append(snap.step(teacher.orders(snap), np.repeat(d[h], 3)))
    np.testing.assert_array_equal(np.repeat(np.array(a_cost), 3, axis=1), np.array(b_cost))


def test_candidates_share_demand_paths_and_the_policys_own_order_costs_its_rollout():
    cfg = RolloutPIConfig(**{**TINY, "window": 7, "rollouts": 3, "horizon": 12})
    st = _streams(5, seed=2)
    st.observe()
    teacher = Teacher(1.0)
    cand, cost, se = score_candidates(st, teacher, cfg, np.random.default_rng(4))
    assert se.shape == (5,) and np.all(se >= 0)
    assert cand.shape == (5, 7) and np.all(np.diff(cand, axis=1) >= 0)
    # the same paths again (same generator): the policy's own order scores its plain rollout on them
    rng = np.random.default_rng(4)
    k, h = cfg.rollouts, cfg.horizon
    demand = np.stack([draw(np.repeat(st.z, k, axis=0), np.repeat(st.t, k) + t, rng) for t in range(h)], axis=1)
    run = st.take(np.arange(5), k)
    total = np.zeros(5 * k)
    for t in range(h):
        if t:
            run.observe()
        total += run.step(teacher.orders(run), demand[:, t])
    own = np.argmax(cand == teacher.orders(st)[:, None], axis=1)
    np.testing.assert_allclose(cost[np.arange(5), own], total.reshape(5, k).mean(-1))


def test_rollout_labels_improve_on_a_poor_teacher():
    """A base-stock teacher with no cap (cap_sd huge) on geometric demand: the best candidate of each state costs
    less than the teacher's own order on the same paths, on average by a clear margin."""
    cfg = RolloutPIConfig(**{**TINY, "window": 11, "rollouts": 16, "horizon": 25})
    dist = ProblemDistribution(families=("geometric",), cycle_probability=0.0, lead_times=(2, 4))
    drawn = dist.sample(40, np.random.default_rng(5))
    st = Streams(drawn["z"], drawn["lead_time"], drawn["penalty"], drawn["holding"], 10, _vae())
    teacher = Teacher(50.0)
    rng = np.random.default_rng(6)
    for _ in range(30):
        st.observe()
        st.step(teacher.orders(st), draw(st.z, st.t, rng))
    st.observe()
    cand, cost, _ = score_candidates(st, teacher, cfg, rng)
    own = cost[np.arange(st.n), np.argmax(cand == teacher.orders(st)[:, None], axis=1)]
    gain = own - cost.min(1)
    assert np.all(gain >= 0) and gain.mean() > 1.0


def test_soft_labels_weigh_candidates_by_their_cost_at_the_noise_scale():
    from lab.rollout_pi import labels

    cand = np.array([[0, 0, 1, 2], [3, 4, 5, 6]])  # the first state's window clipped at 0: order 0 twice
    cost = np.array([[10.0, 10.0, 11.0, 14.0], [5.0, 4.0, 4.0, 9.0]])
    se = np.array([1.0, 0.5])
    y = labels(cand, cost, se, max_order=6)
    assert y.shape == (2, 7) and np.allclose(y.sum(1), 1.0) and np.all(y >= 0)
    e = np.exp(-np.array([0.0, 1.0, 4.0]))
    np.testing.assert_allclose(y[0, :3], e / e.sum())  # order 0 counted once
    assert y[1, 4] == y[1, 5] > y[1, 3] > y[1, 6] and y[1, :3].sum() == 0  # ties share, costs order the rest
    one_hot = labels(cand, cost, se, max_order=6, kind="argmin")
    assert one_hot[0, 0] == 1.0 and one_hot[1, 4] == 1.0 and one_hot.sum() == 2.0
    sharp = labels(cand, cost, np.zeros(2), max_order=6)  # no noise: all weight on the cheapest
    assert sharp[0, 0] == pytest.approx(1.0) and sharp[1, 4] + sharp[1, 5] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="labels must be one of"):
        RolloutPIConfig(**{**TINY, "labels": "hard"})


def test_collect_gives_the_asked_number_of_snapshots_at_fed_beliefs():
    cfg = RolloutPIConfig(**TINY)
    snaps = collect(Teacher(1.0), cfg, _vae(), np.random.default_rng(0))
    assert snaps.n == 24 and snaps.t.max() < 30 and np.all(np.isfinite(snaps.belief)) and snaps.belief.any()


@pytest.mark.timeout(300)
def test_a_tiny_run_trains_resumes_and_acts_through_the_benchmarks_evaluation(tmp_path):
    cfg = RolloutPIConfig(**TINY)
    path = train_rollout_pi(cfg, tmp_path, progress=False)
    log = json.loads((tmp_path / "train.json").read_text())
    assert [h["iteration"] for h in log["history"]] == [-1, 0, 1]
    assert all(h["rollout_gain_per_state"] >= 0 for h in log["history"][1:])
    before = path.stat().st_mtime_ns
    again = train_rollout_pi(cfg, tmp_path, progress=False)  # done: nothing more to train
    assert again.stat().st_mtime_ns == before
    more = RolloutPIConfig(**{**TINY, "iterations": 3})
    with pytest.raises(ValueError, match="another config"):
        train_rollout_pi(more, tmp_path, progress=False)
    policy = RolloutPolicy.load(path)
    inst = instance("p10-L3-poisson")
    d = inst.demand.sample((5, 40), np.random.default_rng(0))
    got = run_policy(policy, inst, d, {"observation": "censored"}, (20, 40))
    assert got["profit_prefix"][40].shape == (5,) and np.all(np.isfinite(got["profit_prefix"][40]))
    # the loaded network is the trained one: the same orders as the saved state
    again_policy = RolloutPolicy.load(path, num_streams=3)
    s = np.zeros((3, 13))
    s[:, 10:] = [3, 10, 1]
    c = np.tile([0.0, 1.0, 1.0, 0.0], (3, 1))
    np.testing.assert_array_equal(policy.with_streams(3).step(s, c), again_policy.step(s, c))
    assert torch.equal(next(policy.net.parameters()), next(again_policy.net.parameters()))


def test_the_belief_is_reused_by_a_run_that_changes_only_the_learner_and_retrained_otherwise(tmp_path):
    from cogol_ros.learn.censored_belief import CensoredBeliefConfig
    from cogol_ros.learn.censored_belief import belief as censored_belief

    def belief(cfg, path):
        return censored_belief(CensoredBeliefConfig.of(cfg), path)

    cfg = RolloutPIConfig(**TINY)
    first = belief(cfg, tmp_path / "belief.safetensors")
    learner_only = RolloutPIConfig(**{**TINY, "epochs": 5, "window": 3})
    again = belief(learner_only, tmp_path / "belief.safetensors")
    for (k, a), b in zip(first.state_dict().items(), again.state_dict().values()):
        assert torch.equal(a, b), k
    retrained = belief(RolloutPIConfig(**{**TINY, "vae_steps": 3}), tmp_path / "belief.safetensors")
    assert any(not torch.equal(a, b) for a, b in zip(first.state_dict().values(), retrained.state_dict().values()))


def test_the_rollout_check_script_runs_both_checks_on_a_tiny_config(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("rollout_check", Path(__file__).resolve().parents[1] / "lab" / "scripts" /
                                                  "rollout_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    bel = tmp_path / "belief.safetensors"
    c = mod.clone_check(bel, {**TINY, "iterations": 1})
    assert bel.exists() and 0 <= c["train_accuracy"] <= 1 and c["clone_cost_per_period"] > 0
    assert c["teacher_cost_per_period"] > 0 and c["config"]["iterations"] == 1
    lev = mod.clone_level_check(bel, {**TINY, "iterations": 1})
    assert set(lev) == {"config", "all_features", "without_stock", "without_stock_with_mean_sales"}
    for v in (v for k, v in lev.items() if k != "config"):
        assert 0 <= v["train_accuracy"] <= 1 and v["clone_cost_per_period"] > 0 and v["level_mean_abs_error"] >= 0
    b = mod.belief_check(bel, {**TINY, "iterations": 1})
    assert set(b["r2"]) == {"belief", "mean_sales", "belief_and_mean_sales"} and b["states"] == 24
    assert all(np.isfinite(v) and v <= 1 for v in b["r2"].values())
    assert len(b["posterior_variance"]) == len(b["belief_mean_abs"]) == 2
    rng = np.random.default_rng(0)
    x = rng.random((200, 2))
    y = 3 * x[:, 0] + 0.01 * rng.standard_normal(200)
    assert mod._r2(x, y, np.arange(200) < 100) > 0.99 and mod._r2(x[:, 1:], y, np.arange(200) < 100) < 0.1
    assert set(b["r2_belief"]) == {"log_demand_mean", "log_dispersion", "cyclic"}
    assert set(b["r2_belief_quadratic"]) == {"demand_mean", "log_demand_mean", "log_dispersion", "cyclic"}
    q = mod._quadratic(x)
    assert q.shape == (200, 5) and np.allclose(q[:, 3], x[:, 0] * x[:, 1])
    assert mod._r2(q, x[:, 0] ** 2 - x[:, 1] ** 2, np.arange(200) < 100) > 0.999
    kl = mod.belief_kl_check(bel, {**TINY, "iterations": 1}, settings=((0.1, 1, 2), (0.1, 4, 2)))
    assert set(kl) == {"config", "kl0.1_steps1_updates2", "kl0.1_steps4_updates2"}
    assert (tmp_path / "belief_kl0.1_steps4_updates2.safetensors").exists()
    assert mod.setting_name(0.1, 1, 1500) == "0.1"  # the first settings' keys, as in the committed result
    assert mod.setting_name(0.1, 1, 1500, 4) == "kl0.1_steps1_updates1500_latent4"
    pick = {"config": {}, "a": {"r2_belief_quadratic": {"log_demand_mean": 0.2}},
            "0.3": {"r2_belief_quadratic": {"log_demand_mean": 0.4}}, "b": "kept"}
    assert mod.chosen_setting(pick) == "0.3"
    tr = mod.belief_traces_check(bel, {**TINY, "iterations": 1}, kl_result=pick, per_z=3, length=12)
    assert tr["setting"] == "0.3" and sorted(set(tr["splits"].values())) == ["test", "train"]
    assert len(tr["traces"]) == mod.TRACE_TRAIN + 2 and len(tr["traces"]["poisson mean 10"]["mean"]) == 12
    assert len(tr["separation"]["between_over_within_test"]) == 2
    wide = mod.belief_kl_check(bel, {**TINY, "iterations": 1}, settings=((0.1, 1, 2, 3),))
    assert len(wide["kl0.1_steps1_updates2_latent3"]["posterior_variance"]) == 3
    assert mod.setting_name(0.1, 1, 2, 3, (2, 3)) == "kl0.1_steps1_updates2_latent3_reads2-3"
    assert mod.setting_fields({}, (0.1, 1, 2, 3, (2, 3)))["vae"]["decoder_channels"] == [2, 3]
    one = kl["kl0.1_steps1_updates2"]
    assert len(one["posterior_variance"]) == 2 and set(one["r2"]) == set(b["r2"])
    table = mod.belief_table({"belief": b, "belief-kl": {"0.3": one}, "belief-traces": None}).splitlines()
    assert len(table) == 4 and table[2].startswith("| 1 | 1 | 1500 | 2 | all of c |")
    assert table[3].startswith("| 0.3 | 1 | 1500 | 2 | all of c | ") and "nan" not in table[3]
    kept = dict.fromkeys(mod.MEASURES, "kept")  # a setting measured before: kept, not trained again
    again = mod.belief_kl_check(bel, {**TINY, "iterations": 1}, settings=((0.1, 4, 2),), done={"0.1": kept})
    assert again["0.1"] == kept and set(again) == {"config", "0.1", "kl0.1_steps4_updates2"}
    lab = mod.labels_check(bel, TINY)
    assert set(lab) == {"config", "soft", "argmin"}
    assert lab["soft"]["teacher_cost_per_period"] == lab["argmin"]["teacher_cost_per_period"]  # same iteration 0
    assert all(v["iteration1_cost_per_period"] > 0 for k, v in lab.items() if k != "config")
