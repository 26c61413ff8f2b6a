"""The learned rows of the lost-sales benchmark (lab.reproduce.lost_sales_learned): the rules' own demand
matrices, a policy scored through the env exactly as the rules' simulator scores them, the paired summary."""
import json

import numpy as np
import pytest
import torch

from cogol_ros.inventory.lost_sales_benchmark import INSTANCES, instance
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, simulate_cbs
from lab.reproduce.lost_sales import LostSalesExperiment, _cold_start, _samples
from lab.reproduce.lost_sales_learned import (LostSalesLearnedExperiment, cold_matrix, evaluate_instance,
                                                    long_run_matrix, rule_trajectories, run_policy, summary)

SMALL = LostSalesExperiment(instances=("p5-L3-geometric",), trajectories=30, periods=400, warmup=20,
                            tune_trajectories=5, horizons=(50, 120), myopic_trajectories=5)


class CappedBaseStockActs:
    """CBS as an `evaluate.Acting` over the env's observation (on hand + pipeline = position)."""

    algo = "cbs"

    def __init__(self, level, cap, num_streams=1, lead_time=3):
        self.level, self.cap, self.num_streams, self.lead_time = level, cap, num_streams, lead_time

    def with_streams(self, n):
        return CappedBaseStockActs(self.level, self.cap, n, self.lead_time)

    def reset(self, idx=None):
        pass

    def step(self, state, situation, z=None):
        position = state[:, 0] + state[:, 1:10].sum(-1)
        return np.minimum(np.maximum(self.level - position, 0), self.cap)[:, None].astype(float)


def test_the_matrices_are_the_rules_own():
    inst = instance("p5-L3-geometric")
    index = list(INSTANCES).index(inst.id)
    full = _samples(inst, SMALL, index)
    np.testing.assert_array_equal(cold_matrix(inst, SMALL, index), full["cold"])
    np.testing.assert_array_equal(long_run_matrix(inst, SMALL, index, 7), full["long_run"][:7])


def test_a_policy_through_the_env_scores_as_the_rules_simulator_per_trajectory():
    inst = instance("p5-L3-geometric")
    d = cold_matrix(inst, SMALL, 5)
    got = run_policy(CappedBaseStockActs(45, 9), inst, d, {"observation": "censored"}, SMALL.horizons, warmup=10)
    sim = simulate_cbs(d, inst.lead_time, inst.holding, inst.penalty, [45], [9], 0, SMALL.horizons)
    for t in SMALL.horizons:
        np.testing.assert_allclose(got["profit_prefix"][t], sim.profit_prefix[t][0], rtol=0, atol=1e-12)
    warm = simulate_cbs(d, inst.lead_time, inst.holding, inst.penalty, [45], [9], 10)
    np.testing.assert_allclose(got["cost"], warm.cost[0], rtol=1e-12)


def _committed(inst, exp, index):
    d = _samples(inst, exp, index)
    params = {"base_stock": {"level": 40}, "capped_base_stock": {"level": 45, "cap": 9}}
    return {"tuned": params, "cold_start_profit": _cold_start(inst, exp, d["cold"], params)}, d["cold"]


def test_rule_trajectories_are_the_committed_runs_and_a_changed_run_is_refused():
    inst = instance("p5-L3-geometric")
    committed, cold = _committed(inst, SMALL, 5)
    per = rule_trajectories(inst, SMALL, committed, cold)
    for key in ("bs_true", "cbs_true", "online_rule"):
        for t in SMALL.horizons:
            assert per[key][t].shape == (30,)
            assert per[key][t].mean() == pytest.approx(committed["cold_start_profit"][str(t)][key], abs=1e-9)
    committed["tuned"]["capped_base_stock"]["cap"] = 10
    with pytest.raises(RuntimeError, match="not the committed run"):
        rule_trajectories(inst, SMALL, committed, cold)


def test_paired_differences_and_the_cell_count(tmp_path, monkeypatch):
    inst = instance("p5-L3-geometric")
    index = list(INSTANCES).index(inst.id)
    committed, cold = _committed(inst, SMALL, index)
    rules = rule_trajectories(inst, SMALL, committed, cold)
    exp = LostSalesLearnedExperiment(instances=(inst.id,), long_run_trajectories=4, rules_dir=str(tmp_path))
    monkeypatch.setattr(LostSalesLearnedExperiment, "rules", property(lambda self: SMALL))
    res = evaluate_instance(CappedBaseStockActs(45, 9), "cbs-acts", inst, exp, rules, {})
    for t in SMALL.horizons:
        row = res["cold_start_profit"][str(t)]
        # the same policy as the CBS rule on the same demand: every paired difference is exactly zero
        assert row["cbs-acts_minus_cbs_true"] == 0.0 and row["cbs-acts_minus_cbs_true_se"] == 0.0
        assert row["cbs-acts"] == pytest.approx(committed["cold_start_profit"][str(t)]["cbs_true"], abs=1e-12)
        assert row["cbs-acts_minus_online_rule"] == pytest.approx(
            row["cbs-acts"] - committed["cold_start_profit"][str(t)]["online_rule"], abs=1e-9)
    assert res["long_run_cost"]["trajectories"] == 4
    (tmp_path / "instances").mkdir()
    committed["long_run_cost"] = {"base_stock": {"mean": 30.0}, "capped_base_stock": {"mean": 29.0}}
    for t in SMALL.horizons:  # one cell the policy clears by its 95% bound, one it does not
        committed["cold_start_profit"][str(t)]["published_online"] = (res["cold_start_profit"][str(t)]["cbs-acts"]
                                                                      + (-5.0 if t == 50 else 5.0))
    (tmp_path / "instances" / f"{inst.id}.json").write_text(json.dumps({"result": committed}))
    out = summary({"cbs-acts": {inst.id: res}}, exp)
    assert out["cells"] == 2 and out["cells_above_published"] == {"cbs-acts": 1}
    cell = out["instances"][inst.id]["profit"]["120"]
    assert cell["cbs-acts"] == res["cold_start_profit"]["120"]["cbs-acts"] and "online_rule" in cell
    assert out["relative_to_cbs"]["cbs-acts"]["profit_at_T_mean_relative"] == pytest.approx(0.0, abs=1e-12)
    from lab.reproduce.lost_sales_learned import markdown_table

    table = markdown_table({"summary": out})
    assert "| cbs-acts | 1 | +0.00% |" in table and "(of 2)" in table


ROLLOUT_TINY = dict(iterations=1, envs=4, episode_length=10, states_per_iteration=8, chunk=8, window=3, rollouts=2,
                    horizon=3, hidden=(8,), epochs=1, batch_size=8, vae={"decoder_target": "level", "hidden": 8},
                    vae_sequences=4, vae_length=5, vae_steps=1)
TINY = {"total_steps": 80, "num_envs": 2, "learning_starts": 40, "vae_pretrain_steps": 2, "vae_updates_per_episode": 1,
        "checkpoint_every_episodes": 1, "buffer_size": 1000}
HINDSIGHT_TINY = {"episodes": 1, "envs": 4, "episode_length": 10, "window": 5, "hidden": (8,), "support": 64}


def _tiny_rules(tmp_path, monkeypatch):
    """One instance's committed rule result of the SMALL protocol (with long-run costs) in a rules folder, and the
    learned protocol's rules made SMALL: (instance, folder)."""
    inst = instance("p5-L3-geometric")
    committed, _ = _committed(inst, SMALL, list(INSTANCES).index(inst.id))
    committed["long_run_cost"] = {"base_stock": {"mean": 30.0}, "capped_base_stock": {"mean": 29.0}}
    rules_dir = tmp_path / "rules"
    (rules_dir / "instances").mkdir(parents=True)
    (rules_dir / "instances" / f"{inst.id}.json").write_text(json.dumps({"result": committed}))
    monkeypatch.setattr(LostSalesLearnedExperiment, "rules", property(lambda self: SMALL))
    return inst, rules_dir


@pytest.mark.timeout(300)
def test_the_protocol_trains_every_algorithm_over_the_distribution_and_scores_it_tiny(tmp_path, monkeypatch):
    from lab.reproduce.lost_sales_learned import run_lost_sales_learned

    inst, rules_dir = _tiny_rules(tmp_path, monkeypatch)
    exp = LostSalesLearnedExperiment(instances=(inst.id,), episode_length=20, hidden=(16, 16), num_offline_per_z=2,
                                     vae={"decoder_target": "level", "hidden": 8}, train_overrides=TINY,
                                     long_run_trajectories=3, rules_dir=str(rules_dir), rollout_pi=ROLLOUT_TINY,
                                     hindsight=HINDSIGHT_TINY)
    out = tmp_path / "out"
    result = run_lost_sales_learned(out, exp)
    algos = ("cogol", "cogol-no-offdyn", "situational", "oracle")
    assert set(result["per_policy"]) == set(algos) | {"rollout-pi", "hindsight", "hindsight-no-belief"}
    # the hindsight row feeds the rollout learner's belief (trained once), the other row none
    from cogol_ros.inventory.hindsight_po import HindsightPolicy
    with_belief = HindsightPolicy.load(out / "runs" / "hindsight" / "seed0" / "policy.safetensors")
    assert with_belief.vae is not None and with_belief.cfg.belief_settings["vae_steps"] == ROLLOUT_TINY["vae_steps"]
    assert HindsightPolicy.load(out / "runs" / "hindsight-no-belief" / "seed0" / "policy.safetensors").vae is None
    assert not (out / "runs" / "hindsight" / "seed0" / "belief.safetensors").exists()
    assert np.isfinite(result["summary"]["instances"][inst.id]["profit"]["50"]["rollout-pi_minus_online_rule"])
    for algo in algos:
        saved = json.loads((out / "runs" / algo / "seed0" / "train.json").read_text())
        assert saved["config"]["env_kwargs"]["problems"] == exp.problems
        assert saved["history"][-1]["step"] == 80
        row = result["summary"]["instances"][inst.id]["profit"]["120"]
        assert np.isfinite(row[algo]) and np.isfinite(row[f"{algo}_minus_cbs_true_se"])
    assert json.loads((out / "lost-sales-learned.json").read_text())["summary"]["cells"] == 0  # none at T = 50, 120
    assert (out / "lost-sales-learned.png").stat().st_size > 1000
    # a second run resumes: nothing is trained or evaluated again
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*.json") if "eval" in p.parts or p.name == "train.json"}
    run_lost_sales_learned(out, exp)
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items())
    # a fresh clone has the committed eval/ files, not the ignored runs/: nothing is trained or scored again
    import shutil
    shutil.rmtree(out / "runs")
    again = run_lost_sales_learned(out, exp)
    assert again["summary"] == result["summary"] and not (out / "runs").exists()
    # a run limited to some rows scores those and keeps every row an earlier run scored (partial runs add up,
    # one after another or side by side), not a row whose eval/ files are gone; it refuses a row the protocol lacks
    shutil.rmtree(out / "eval" / "oracle")
    assert set(run_lost_sales_learned(out, exp, rows=("hindsight",))["per_policy"]) == set(result["per_policy"]) - {"oracle"}
    with pytest.raises(ValueError, match="no rows"):
        run_lost_sales_learned(out, exp, rows=("ppo",))


def test_rows_are_paired_over_instances_against_the_online_rule_and_each_other():
    from lab.reproduce.lost_sales_learned import paired_over_instances

    ids = ("p5-L1-poisson", "p5-L3-poisson", "p10-L1-poisson")
    exp = LostSalesLearnedExperiment(instances=ids)
    block = {"instances": {i: {"profit": {"200": {"online_rule": 40.0 + k, "hindsight": 40.5 + k,
                                                  "hindsight-no-belief": 40.25 + k + 0.01 * k}}}
                           for k, i in enumerate(ids)}}
    per_policy = {"hindsight": dict.fromkeys(ids, {}), "hindsight-no-belief": dict.fromkeys(ids, {})}
    out = paired_over_instances(block, per_policy, exp)
    assert set(out) == {"hindsight-online_rule", "hindsight-no-belief-online_rule", "hindsight-hindsight-no-belief"}
    assert out["hindsight-online_rule"]["200"]["mean"] == pytest.approx(0.5)
    assert out["hindsight-online_rule"]["200"]["n"] == 3
    assert out["hindsight-hindsight-no-belief"]["200"]["diffs"] == pytest.approx([0.25, 0.24, 0.23])
    assert out["hindsight-hindsight-no-belief"]["200"]["holds"] == "above"
    # the SAC rows are paired one ingredient apart, where both are scored
    for k, i in enumerate(ids):
        block["instances"][i]["profit"]["200"].update({"cogol": 41.0 + k, "situational": 40.0 + k + 0.1 * k})
    per_policy.update({"cogol": dict.fromkeys(ids, {}), "situational": dict.fromkeys(ids, {})})
    out = paired_over_instances(block, per_policy, exp)
    assert {"cogol-situational", "hindsight-hindsight-no-belief"} <= set(out)
    assert "cogol-cogol-no-offdyn" not in out and "oracle-cogol" not in out
    assert out["cogol-situational"]["200"]["diffs"] == pytest.approx([1.0, 0.9, 0.8])


def test_seed_claims_pair_training_seeds_averaged_over_instances_with_holm():
    from lab.reproduce.lost_sales_learned import seed_claims

    ids = ("p5-L1-poisson", "p10-L1-poisson")
    claims = ({"name": "belief, cold", "a": "hindsight", "b": "hindsight-no-belief", "T": 200},
              {"name": "belief, late", "a": "hindsight", "b": "hindsight-no-belief", "T": 2000})
    exp = LostSalesLearnedExperiment(instances=ids, seeds=(0, 1, 2), algos=(), rollout_pi=None, claims=claims)
    gain = {"200": [0.30, 0.20, 0.25], "2000": [0.01, -0.02, 0.02]}  # per seed, the same on both instances
    per_policy = {}
    for k in exp.seeds:
        for row, add in (("hindsight", 1.0), ("hindsight-no-belief", 0.0)):
            name = f"{row}/seed{k}"
            per_policy[name] = {i: {"cold_start_profit": {h: {name: 40.0 + j + k + add * g[k]} for h, g in gain.items()}}
                                for j, i in enumerate(ids)}
    out = seed_claims(per_policy, exp)
    cold, late = out["claims"]
    assert cold["mean"] == pytest.approx(0.25) and cold["n"] == 3 and cold["comparison"] == "hindsight-hindsight-no-belief"
    assert cold["per_seed"]["hindsight"]["1"] - cold["per_seed"]["hindsight-no-belief"]["1"] == pytest.approx(0.20)
    assert late["mean"] == pytest.approx(1 / 300) and not late["holds"]
    assert cold["p_holm"] == pytest.approx(min(1.0, 2 * min(cold["p"], late["p"]))) and cold["holds"]
    del per_policy["hindsight/seed2"]["p10-L1-poisson"]  # an instance not scored for every seed is left out
    assert seed_claims(per_policy, exp)["claims"][0]["where"] == "T = 200, 1 instances"
    with pytest.raises(ValueError, match="claim"):
        LostSalesLearnedExperiment(instances=ids, seeds=(0, 1), algos=(), claims=({"name": "x", "a": "cogol",
                                                                                   "b": "hindsight", "T": 200},))
    with pytest.raises(ValueError, match="2 seeds"):
        LostSalesLearnedExperiment(instances=ids, seeds=(0,), algos=(), claims=claims)


@pytest.mark.timeout(300)
def test_a_seeds_protocol_trains_each_seeds_belief_and_reports_its_claims_tiny(tmp_path, monkeypatch):
    """"lyu16-belief-seeds" in miniature: hindsight rows only, two seeds, each with its own belief of the protocol's
    settings, and summary.confirmatory over the seeds."""
    from cogol_ros.inventory.hindsight_po import HindsightPolicy
    from lab.reproduce.lost_sales_learned import BELIEF_CLAIMS, run_lost_sales_learned

    inst, rules_dir = _tiny_rules(tmp_path, monkeypatch)
    claims = tuple({**c, "T": t} for c, t in zip(BELIEF_CLAIMS, (50, 120)))
    belief = {"vae": {"decoder_target": "level", "hidden": 8, "latent_dim": 3, "kl_weight": 0.01}, "vae_sequences": 4,
              "vae_length": 5, "vae_steps": 1}
    exp = LostSalesLearnedExperiment(instances=(inst.id,), seeds=(0, 1), algos=(), rollout_pi=None, claims=claims,
                                     hindsight={**HINDSIGHT_TINY, "belief_settings": belief}, long_run_trajectories=3,
                                     rules_dir=str(rules_dir), version="lyu16-belief-seeds")
    out = tmp_path / "out"
    import lab.reproduce.lost_sales_learned as lsl
    train_runs, scored_before = lsl.train_runs, {}

    def watched(out_, exp_, rows=None, seeds=None):  # what is scored when each seed starts training
        scored_before[seeds] = sorted(p.name for p in (out_ / "eval").glob("*")) if (out_ / "eval").exists() else []
        return train_runs(out_, exp_, rows, seeds)

    monkeypatch.setattr(lsl, "train_runs", watched)
    result = run_lost_sales_learned(out, exp)
    assert set(result["per_policy"]) == {f"{r}/seed{k}" for r in ("hindsight", "hindsight-no-belief") for k in (0, 1)}
    # seed by seed: seed 0's eval/ files are written (and could be committed) before seed 1 trains
    assert scored_before == {(0,): [], (1,): ["hindsight-no-belief_seed0", "hindsight_seed0"]}
    beliefs = [HindsightPolicy.load(out / "runs" / "hindsight" / f"seed{k}" / "policy.safetensors").vae for k in (0, 1)]
    assert all(v.config.latent_dim == 3 for v in beliefs)
    assert any(not torch.equal(a, b) for a, b in zip(beliefs[0].state_dict().values(), beliefs[1].state_dict().values()))
    conf = result["summary"]["confirmatory"]
    assert conf["protocol"] == "lyu16-belief-seeds" and [c["name"] for c in conf["claims"]] == [c["name"] for c in claims]
    for c in conf["claims"]:
        assert c["n"] == 2 and np.isfinite(c["mean"]) and 0 <= c["p"] <= c["p_holm"] <= 1


def test_the_relabel_check_measures_what_relabelled_sales_contradict():
    from lab.checks.lost_sales_relabel import summarise

    shelf = np.array([10.0, 10.0, 4.0, 4.0])
    sales = np.array([6.0, 10.0, 4.0, 2.0])  # the real period: the second and third emptied their shelf
    imagined = np.array([12.0, 10.0, 3.0, 2.0])  # the first is more than the shelf held
    flag = np.array([0.0, 0.9, 0.8, 0.1])  # the first says no stock-out while its sales emptied the shelf; the third
    out = summarise(imagined, flag, shelf, sales, sales == shelf, sales, sales == shelf, sales)  # says one, left 1
    assert out["infeasible_share"] == 0.25 and out["flag_contradicts_share"] == 0.5
    assert out["left_mismatch_mean"] == pytest.approx((6 + 0 + 1 + 0) / 4)
    assert out["test_redraw_sales_mae"] == 0.0 and out["real_stockout_share"] == 0.5


@pytest.mark.timeout(300)
def test_the_relabel_check_runs_on_a_trained_cogol_run_tiny(tmp_path):
    from lab.checks.lost_sales_relabel import check
    from cogol_ros.learn.trainer import train

    exp = LostSalesLearnedExperiment(episode_length=20, hidden=(16, 16), num_offline_per_z=2,
                                     vae={"decoder_target": "level", "hidden": 8}, train_overrides=TINY)
    train(exp.train_config("cogol", 0), tmp_path / "cogol", progress=False, tensorboard=False)
    out = check(tmp_path / "cogol", episodes=2)
    assert out["tuples"] == 2 * TINY["num_envs"] * 20
    assert set(out["per_test_process"]) == {"poisson, mean 10", "geometric, mean 10"}  # the offline test processes
    assert sum(s["n"] for s in out["per_test_process"].values()) == out["tuples"]
    p = out["pooled"]
    assert 0 <= p["infeasible_share"] <= 1 and p["test_sales_mean"] <= p["shelf_mean"]
    with pytest.raises(ValueError, match="not a run that relabels"):
        train(exp.train_config("situational", 0), tmp_path / "sit", progress=False, tensorboard=False)
        check(tmp_path / "sit")
