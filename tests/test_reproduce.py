"""CI-sized runs of the experiments of `cogol reproduce`: the same code paths, tiny budgets."""
import json
from dataclasses import asdict

import numpy as np
import pytest

from lab.reproduce import TrackingExperiment, run_tracking


@pytest.mark.timeout(300)
def test_tracking_experiment_writes_json_and_plot(tmp_path):
    exp = TrackingExperiment(seeds=(0, 1), algos=("situational", "cogol"), steps=400, eval_episodes=2, workers=1,
                             train_overrides={"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5,
                                              "vae_updates_per_episode": 1, "num_offline_per_z": 2,
                                              "sac": {"batch_size": 16}},
                             hidden=(16, 16))
    result = run_tracking(tmp_path, exp)
    saved = json.loads((tmp_path / "tracking.json").read_text())
    assert (tmp_path / "tracking.png").stat().st_size > 1000
    assert saved["test_z"] == ["1.5", "3", "3.5"] and set(saved["table"]) == {"situational", "cogol"}
    for algo in ("situational", "cogol"):
        row = saved["table"][algo]["per_z"]["3.5"]
        assert len(row["seeds"]) == 2 and row["ci95"][0] <= row["mean"] <= row["ci95"][1]
    assert set(result["gain_extrapolation"]) == {"3", "3.5"}
    summary = saved["summary"]  # per-seed paired differences and IQM (docs/results.md's rule for claims)
    assert summary["seeds"] == 2 and set(summary["paired"]) == {"cogol-situational"}
    gain = summary["paired"]["cogol-situational"]["3.5"]
    seeds = {a: [r["per_z"]["3.5"] for r in sorted(saved["runs"], key=lambda r: r["seed"]) if r["algo"] == a]
             for a in ("cogol", "situational")}
    assert gain["diffs"] == pytest.approx(list(np.subtract(seeds["cogol"], seeds["situational"])))
    assert set(summary["iqm"]["test"]) == {"cogol", "situational"}
    ref = saved["reference"]
    assert all(ref["pd-told-z"][z] > ref["pd-only-c"][z] for z in saved["test_z"])
    for r in saved["runs"]:  # the decoder check: the imagined target speed per test z, for the runs with a VAE
        if r["algo"] == "situational":
            assert r["decoder_check"] is None
        else:
            check = r["decoder_check"]
            assert set(check) == set(saved["test_z"])
            assert all(abs(check[z]["true_speed"] - float(z)) < 0.1 for z in check)  # the true process's own
            assert all(np.isfinite(check[z]["imagined_speed"]) and check[z]["imagined_step_std"] > 0 for z in check)
    again = run_tracking(tmp_path, exp)  # an interrupted experiment re-run trains only what is missing
    assert [r["trained_now"] for r in again["runs"]] == [False] * 4 and again["runs_trained_now"] == 0
    assert [r["train_seconds"] for r in again["runs"]] == [r["train_seconds"] for r in result["runs"]]
    assert [r["per_z"] for r in again["runs"]] == [r["per_z"] for r in result["runs"]]


def test_belief_figure(tmp_path):
    from lab.reproduce import BeliefExperiment, run_belief

    result = run_belief(tmp_path, BeliefExperiment(length=60))
    assert result["protocol"]["version"] == "200-steps" and result["protocol"]["length"] == 60
    assert (tmp_path / "belief.png").stat().st_size > 1000
    mean = __import__("numpy").asarray(result["belief_mean"])
    assert mean.shape == (4, 60, 2)
    assert set(result["step_rmse"]) == {"0.5", "1.5", "2.5", "3.5"}
    # the shipped checkpoint's decoder orders the four target speeds and recovers the middle of the training
    # range within 10% + 0.05 rad/s (the sample noise of 60 steps is ~0.03 rad/s; the headline checkpoint,
    # tracking "confirmatory" seed 3, underestimates them by 0.15-0.20 over these 60 steps, as it does 3.5 by 6.5%
    # on the figure's sequence, docs/results/belief.md); at the slowest training z only within 0.35
    speed = result["mean_reconstructed_speed"]
    assert speed["0.5"] < speed["1.5"] < speed["2.5"] < speed["3.5"]
    for z in ("1.5", "2.5"):
        assert abs(speed[z] - float(z)) < 0.1 * float(z) + 0.05
    assert abs(speed["0.5"] - 0.5) < 0.35


TINY = {"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5, "vae_updates_per_episode": 1,
        "num_offline_per_z": 2, "sac": {"batch_size": 16}}


@pytest.mark.timeout(300)
def test_cheetah_experiment_writes_json_and_plot(tmp_path):
    from lab.reproduce import CheetahExperiment, run_cheetah

    exp = CheetahExperiment(seeds=(0, 1), steps=400, eval_episodes=2, workers=1, hidden=(16, 16), train_overrides=TINY)
    result = run_cheetah(tmp_path, exp)
    saved = json.loads((tmp_path / "cheetah.json").read_text())
    assert (tmp_path / "cheetah.png").stat().st_size > 1000
    assert set(saved["table"]) == {"situational", "cogol-no-offdyn", "cogol"}
    assert saved["test_z"] == ["0.5,0.05", "1,0.03", "1.5,0.04", "2,0.02"]
    # the patterns: training goals never rise, test goals never fall, and they do move
    for name, sign in (("train", -1), ("test", 1)):
        goals = __import__("numpy").asarray(saved["patterns"][name])
        steps = sign * __import__("numpy").diff(goals, axis=1)
        assert (steps >= 0).all() and (goals[:, -1] != goals[:, 0]).all()
    for tr in result["traces"].values():
        assert len(tr["x"]) == len(tr["goal"]) == 201
    assert set(result["gain_test"]) == set(saved["test_z"])
    assert all(len(r["curve"]) >= 1 for r in saved["runs"])
    checks = {r["algo"]: r["decoder_check"] for r in saved["runs"]}
    assert checks["situational"] is None
    true = checks["cogol"]["test"]
    assert true["true_mean_step"] > 0 and true["true_backward_jumps"] == 0 and true["true_forward_jumps"] > 0
    # where the policies took the cheetah (lab/scripts/cheetah_coverage.py): one episode per pattern and seed
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "cheetah_coverage", Path(__file__).resolve().parents[1] / "lab" / "scripts" / "cheetah_coverage.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    cov = script.main([str(tmp_path / "cheetah.json"), "--algo", "cogol"])
    assert cov["train"]["steps"] == cov["test"]["steps"] == 2 * 4 * 201
    shown = result["traces"]["cogol"]  # the figure's trace is one of the test episodes counted
    assert cov["test"]["min"] <= min(shown["x"]) and max(shown["x"]) <= cov["test"]["max"]
    with pytest.raises(SystemExit, match="no run of 'oracle'"):
        script.main([str(tmp_path / "cheetah.json"), "--algo", "oracle"])


def test_position_coverage_counts_the_steps_ahead_of_and_behind_the_start():
    from lab.reproduce.cheetah import position_coverage

    cov = position_coverage([[0.0, 0.6, 1.0], [-0.4, -0.6, 0.5]], ahead=0.5)
    assert cov == {"ahead": 2 / 6, "behind": 1 / 6, "max": 1.0, "min": -0.6, "steps": 6}


@pytest.mark.timeout(300)
def test_a_protocol_that_keeps_its_checks_stands_on_a_fresh_clone_without_checkpoints(tmp_path):
    """`Protocol.run_checks`: each run's checks and trace are stored with its result, so that a clone with the
    committed run results and none of the ignored checkpoints trains nothing again and writes the same result."""
    import shutil

    from lab.reproduce import CheetahExperiment, run_cheetah
    from lab.reproduce.runs import result_path

    exp = CheetahExperiment(seeds=(0, 1), steps=400, eval_episodes=2, workers=1, hidden=(16, 16), train_overrides=TINY,
                            algos=("situational", "cogol"), run_checks="lab.reproduce.cheetah:run_checks")
    first = run_cheetah(tmp_path, exp)
    run_dirs = sorted((tmp_path / "runs" / "cheetah-goal").iterdir())
    stored = [json.loads(result_path(d).read_text())["result"] for d in run_dirs]
    assert all(set(r["checks"]) == {"decoder_check", "trace"} for r in stored)
    for d in run_dirs:  # a fresh clone: the committed run results, not the checkpoints
        shutil.rmtree(d)
    again = run_cheetah(tmp_path, exp)
    assert again["runs_trained_now"] == 0
    for key in ("table", "traces", "summary"):
        assert again[key] == first[key], key
    assert [r["decoder_check"] for r in again["runs"]] == [r["decoder_check"] for r in first["runs"]]
    assert all("checks" not in r for r in again["runs"])  # the checks go where they always went
    # a VAE run whose stored result lacks them (stored before its protocol kept them) cannot be assembled
    path = result_path(run_dirs[0])  # cogol_s0
    doc = json.loads(path.read_text())
    assert doc["result"]["algo"] == "cogol"
    del doc["result"]["checks"]
    path.write_text(json.dumps(doc))
    with pytest.raises(FileNotFoundError, match="no checkpoint and its stored result no checks"):
        run_cheetah(tmp_path, exp)


@pytest.mark.timeout(300)
def test_inventory_experiment_against_the_classical_rules_with_a_csv_history(tmp_path):
    from cogol_ros import data
    from lab.reproduce import InventoryExperiment, run_inventory
    from lab.reproduce.inventory import spec_reward_scale
    from cogol_ros.inventory.rules import DEPLOYABLE, REFERENCES, load_rule

    exp = InventoryExperiment(seeds=(0,), algos=("situational", "cogol"), steps=400, eval_episodes=4, workers=1,
                              history_episodes=4, offline_per_z=2, tuning_episodes=16, tuning_rounds=2,
                              hidden=(16, 16), train_overrides=TINY)
    # the learning set-up is folded into the runs' config; the tiny overrides keep theirs
    assert exp.env_kwargs == {"action": "cover_factor"}  # the agents' action: protocol 4 (its base is tuned first)
    assert exp.train_overrides["normalizer_warmup"] is False and exp.train_overrides["sac"]["batch_size"] == 16
    assert exp.train_overrides["sac"]["reward_scale"] == pytest.approx(1 / 15) == spec_reward_scale({})
    result = run_inventory(tmp_path, exp)
    assert (tmp_path / "inventory.png").stat().st_size > 1000
    assert result["protocol"]["version"] == "5-residual-gamma-0.9" and result["rules_dir"] == "rules"
    assert (tmp_path / result["history_csv"]).is_file()  # named relative to the result, so the folder can move
    hist = data.load(tmp_path / "demand_history.csv")
    assert hist.z is None and hist.num_sequences == 4  # the CSV carries no pattern parameters
    offline = data.load(tmp_path / "offline_test_situations.npz")
    assert offline.num_sequences == 5 * 2 + 2  # test patterns + the known half of the history
    table = result["table"]
    assert set(table) == {*DEPLOYABLE, *REFERENCES, "situational", "cogol"}
    assert result["test_patterns"][-1] == "history" and len(result["test_patterns"]) == 6
    for method in ("best-constant-level", "forecast-told-z", "ewma-order-up-to", "cogol"):
        assert set(result["test_patterns"]) <= set(table[method])
        for row in table[method].values():
            assert 0.0 <= row["fill_rate"] <= 1.0 and row["profit_ci95"][0] <= row["profit"] <= row["profit_ci95"][1]
    assert set(result["test_pooled"]) == set(table) and set(result["env_test_pooled"]) == set(table)
    # per-pattern constant levels follow the demand: strong ice cream (level 30) above the level tuned on
    # the training patterns (levels 10-20), the slow steady one (level 5) below it
    levels = result["rules"]["best-constant-level"]
    assert levels["30,0.8,364,0.8,0.4"]["S"] > result["rules"]["base-stock-tuned"]["S"] > levels["5,0,7,0.1,0.05"]["S"]
    # every tuned rule is a rule file that loads back with its parameters
    ewma = load_rule(tmp_path / "rules" / "ewma-order-up-to.json")
    assert ewma.params == result["rules"]["ewma-order-up-to"] and ewma.info["tuned_on"] == "train"
    assert ewma.action == "order_up_to"  # the rules act in units, the agents in days of cover
    told = load_rule(tmp_path / "rules" / "forecast-told-z_history.json")
    assert told.z[0].tolist() == list(exp.history_z) and not told.input.deployable
    checks = {r["algo"]: r["decoder_check"] for r in result["runs"]}
    assert checks["situational"] is None and checks["cogol"]["demand_rmse_last_value"] > 0
    # the stochastic evaluation is reported beside the deterministic one the table uses
    modes = result["evaluation"]["test_pooled_profit_by_mode"]
    assert result["evaluation"]["used"] == "deterministic" and set(modes) == {"situational", "cogol"}
    assert modes["cogol"]["deterministic"] == pytest.approx(result["test_pooled_profit"]["cogol"])
    assert modes["cogol"]["stochastic"] != modes["cogol"]["deterministic"]
    # ... drawn as SAC draws its actions: the same noise gives the trained agent's own stochastic action
    from cogol_ros.learn.policy import Policy
    from lab.reproduce.inventory import sample_action
    from cogol_ros.learn.trainer import Trainer
    run_dir = tmp_path / "runs" / "inventory" / "situational_s0"
    x = np.random.default_rng(0).uniform(0, 40, size=(5, 7))  # s (on hand, pipeline x 2, forecast), c (3)
    agent = Trainer.resume(run_dir).agent
    drawn = sample_action(Policy.load(run_dir / "policy.safetensors").actor, x, np.random.default_rng(3))
    # float32 through two kernels (the deployed actor's linear layers, the agent's batched ones): equal to a few
    # units in the last place, which depends on the CPU's instruction set (1.4e-6 relative on an AMD EPYC)
    np.testing.assert_allclose(drawn, agent.act(x, generator=np.random.default_rng(3)), rtol=1e-5, atol=1e-6)
    assert not np.allclose(drawn, agent.act(x, deterministic=True))
    cfg = json.loads((tmp_path / "runs" / "inventory" / "cogol_s0" / "train.json").read_text())["config"]
    assert cfg["offline_situations"] == str(tmp_path / "offline_test_situations.npz")
    # a residual on the EWMA rule the table reports: its alpha smooths the forecast, its theta (L + 1) is the base
    ewma_params = result["rules"]["ewma-order-up-to"]
    assert cfg["env_kwargs"] == {"action": "cover_factor", "forecast_alpha": ewma_params["alpha"],
                                 "base_cover": pytest.approx(3 * ewma_params["theta"])}
    assert cfg["normalizer_warmup"] is False
    assert cfg["sac"]["reward_scale"] == pytest.approx(1 / 15) and cfg["sac"]["gamma"] == 0.9  # protocol 5


@pytest.mark.timeout(600)
def test_the_inventory_confirmatory_path_tunes_decodes_the_level_and_writes_its_claims(tmp_path):
    """6-confirmatory's code path at a tiny budget: the tuning stage on the inventory splits, the level_unread VAE
    reading the calendar in COGOL's runs, and `summary.confirmatory` with a rule as a fixed reference."""
    from lab.reproduce import InventoryExperiment, run_inventory
    from lab.reproduce.inventory import CONFIRMATORY_CLAIMS, CONFIRMATORY_LEARNING
    from lab.reproduce.tuning import TuningRule

    claims = tuple(c for c in CONFIRMATORY_CLAIMS if c["b"] != "cogol-no-offdyn")
    exp = InventoryExperiment(seeds=(0, 1), algos=("situational", "cogol"), steps=400, eval_episodes=2, workers=1,
                              history_episodes=4, offline_per_z=2, tuning_episodes=16, tuning_rounds=2,
                              hidden=(16, 16), train_overrides=TINY, claims=claims, version="6-confirmatory",
                              learning={**CONFIRMATORY_LEARNING, "vae_updates_per_episode": 2},
                              tuning=TuningRule(gammas=(0.9, 0.7), target_entropies=(None,), updates_per_step=(0.5,),
                                                seeds=(100,), steps=400))
    result = run_inventory(tmp_path, exp)
    assert set(result["tuning"]["chosen"]) == {"situational", "cogol"}
    cfg = json.loads((tmp_path / "runs" / "inventory" / "cogol_s0" / "train.json").read_text())["config"]
    assert cfg["vae"]["decoder_target"] == "level_unread" and cfg["vae"]["decoder_channels"] == [1, 2]
    assert cfg["sac"]["gamma"] == result["tuning"]["chosen"]["cogol"]["gamma"]
    block = result["summary"]["confirmatory"]
    assert [c["name"] for c in block["claims"]] == [c["name"] for c in claims]
    assert all(np.isfinite(c["mean"]) and c["p_holm"] >= c["p"] for c in block["claims"])


@pytest.mark.timeout(240)
def test_deploy_experiment_equals_offline(tmp_path):
    """The shipped policy through the node stack, a feed node replaying test situations: same returns."""
    import os
    import random

    from lab.reproduce import DeployExperiment, run_deploy

    domain = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(101, 200)
    result = run_deploy(tmp_path, DeployExperiment(z_set="test_extrap", domain_id=domain))
    assert (tmp_path / "deploy.png").stat().st_size > 1000
    assert (tmp_path / result["bag"] / "metadata.yaml").is_file() and (tmp_path / result["situations_csv"]).is_file()
    assert [r["z"] for r in result["rows"]] == [[3.0], [3.5]]
    for r in result["rows"]:
        assert r["ros_return"] == pytest.approx(r["offline_return"], abs=1e-9) and r["safe_actions"] == 0
    first = result["first_run_rewards"]
    assert len(first["ros"]) == 200 and first["ros"] == pytest.approx(first["offline"], abs=1e-12)


def test_belief_and_theory_protocols_refuse_what_they_cannot_run():
    from lab.reproduce import BeliefExperiment, TheoryExperiment

    with pytest.raises(ValueError, match="at least one z and 2 steps"):
        BeliefExperiment(length=1)
    with pytest.raises(ValueError, match="at least one seed"):
        TheoryExperiment(seeds=())


@pytest.mark.timeout(300)
def test_two_protocols_with_the_same_rules_share_one_rule_folder_and_rewrite_the_same_bytes(tmp_path):
    """The rule files of `cogol reproduce inventory` lie in DIR/inventory/rules/<rule set>/, once for every protocol
    whose rules are the same: a second protocol tunes the same rules to the same bytes, and a result that names the
    folder relative to itself finds it."""
    from lab.reproduce.inventory import (InventoryExperiment, rule_set, rules_folder, split_history,
                                               tune_rules, write_history)
    from lab.reproduce.runs import versioned

    small = {"history_episodes": 4, "tuning_episodes": 8, "tuning_rounds": 1, "tuning_grid_points": 5}
    three, four = (versioned(InventoryExperiment, v, **small) for v in ("3-days-of-cover", "4-residual"))
    name = rule_set(asdict(three))
    assert name == rule_set(asdict(four)) and name.startswith("1-sku_")  # a tuning set-up of its own
    shared = tmp_path / "inventory" / "rules" / name
    snapshots = []
    for exp, folder in ((three, "3-days-of-cover"), (four, "4-residual")):
        out = tmp_path / "inventory" / folder
        out.mkdir(parents=True)
        known, _ = split_history(write_history(out, exp), exp)
        tune_rules(exp, known, shared)
        snapshots.append({p.name: p.read_bytes() for p in shared.iterdir()})
        assert rules_folder({"rules_dir": f"../rules/{name}"}, out / "inventory.json") == shared
    assert snapshots[0] == snapshots[1] and len(snapshots[0]) == 4 + 2 * 6  # deployable + references per pattern
    # a result written before results named their folder: the shared folder of the layout, by its protocol
    assert rules_folder({"protocol": asdict(four)}, tmp_path / "inventory" / "4-residual" / "inventory.json") == shared
