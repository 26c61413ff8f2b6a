"""lab/scripts/ship_checkpoints.py: the median-seed rule applied to a tracking and an inventory result, shipping
the protocol's own run or the seed retrained by lab/scripts/retrain_run.py (its scores set beside the row)."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
KW = {"action": "days_of_cover"}  # the agents' action (protocol 3); the rules' files are in units


def _ship():
    spec = importlib.util.spec_from_file_location("ship_checkpoints", ROOT / "lab/scripts/ship_checkpoints.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def inventory_checkpoint(tmp_path_factory):
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    cfg = TrainConfig(env="inventory", algo="cogol", total_steps=300, num_envs=2, learning_starts=200,
                      vae_pretrain_steps=5, vae_updates_per_episode=2, num_offline_per_z=2, env_kwargs=KW,
                      sac=SACConfig(hidden=(16, 16), batch_size=16))
    return Trainer(cfg, tmp_path_factory.mktemp("ckpt")).run(progress=False, tensorboard=False)


def _result(profits: dict[int, list[float]]) -> dict:
    keys = ["p0", "p1", "history"]
    runs = [{"algo": algo, "seed": seed, "rows": {k: {"profit": v + (0 if algo == "cogol" else 5)}
                                                  for k, v in zip(keys, ps)}}
            for algo in ("cogol", "situational") for seed, ps in profits.items()]
    pair = {"mean": -5.0, "ci95": [-5.0, -5.0], "holds": "below", "n": 5, "per_pattern": {"p0": {}}}
    return {"experiment": "inventory", "protocol": {"env_kwargs": KW}, "test_patterns": keys, "runs": runs,
            "rules_dir": "rules",  # the result's rule files, relative to it
            "summary": {"seeds": 5, "paired": {"cogol-situational": pair},
                        "pooled_test_profit": {"cogol": 1.0, "situational": 6.0, "ewma-order-up-to": 3.0},
                        "aims": {"cogol_above_situational": False}}}


def test_the_inventory_rule_ships_the_median_cogol_run_by_pooled_test_profit(tmp_path, inventory_checkpoint):
    import shutil

    from cogol_ros.inventory.rules import make_rule, save_rule

    ship = _ship()
    # pooled (mean over the three test patterns): seed 0 -> 20, 1 -> 5, 2 -> 30, 3 -> 10, 4 -> 40: median is seed 3
    result = _result({0: [10, 20, 30], 1: [5, 5, 5], 2: [30, 30, 30], 3: [0, 10, 20], 4: [40, 40, 40]})
    assert [s for s, _ in ship.inventory_ranking(result)] == [1, 3, 0, 2, 4]
    run = tmp_path / "runs/inventory/cogol_s0"
    run.mkdir(parents=True)
    shutil.copyfile(inventory_checkpoint, run / "policy.safetensors")
    (tmp_path / "rules").mkdir()
    save_rule(make_rule("ewma-order-up-to", {"alpha": 0.3, "theta": 1.2}, {"action": "order_up_to"}),
              tmp_path / "rules/ewma-order-up-to.json")
    sel, policy, rule = ship.select_inventory(result, tmp_path)
    assert sel["seed"] == 0 and sel["rank"] == "3 of 5 (worst first)" and sel["pooled_test_profit"] == 20.0
    # the shipped rule is the tuned one acting in the checkpoint's action, so one sim runs either
    assert policy == run / "policy.safetensors" and rule.env_kwargs == KW and rule.params == {"alpha": 0.3, "theta": 1.2}
    assert sel["paired"] == {"cogol-situational": {"mean": -5.0, "ci95": [-5.0, -5.0], "holds": "below", "n": 5}}
    assert sel["ewma_rule"]["params"] == {"alpha": 0.3, "theta": 1.2} and sel["env_kwargs"] == KW
    json.dumps(sel)  # what inventory_selection.json holds
    # a rule file for another env set-up, an old result without the summary, a missing run: refused
    save_rule(make_rule("ewma-order-up-to", {"alpha": 0.3, "theta": 1.2}, {"num_skus": 2}),
              tmp_path / "rules/ewma-order-up-to.json")
    with pytest.raises(SystemExit, match="env_kwargs"):
        ship.select_inventory(result, tmp_path)
    with pytest.raises(SystemExit, match="no summary"):
        ship.select_inventory({k: v for k, v in result.items() if k != "summary"}, tmp_path)
    shifted = _result({0: [10, 20, 30], 1: [5, 5, 5], 2: [30, 30, 30], 3: [25, 25, 25], 4: [40, 40, 40]})
    with pytest.raises(SystemExit, match="cogol_s3/policy.safetensors is missing"):
        ship.select_inventory(shifted, tmp_path)
    # the retrained seed: its card sets the retrain script's scores beside the result's row
    save_rule(make_rule("ewma-order-up-to", {"alpha": 0.3, "theta": 1.2}, {"action": "order_up_to"}),
              tmp_path / "rules/ewma-order-up-to.json")
    result["protocol"]["version"] = "v"
    report = {"protocol": "v", "policy": str(run / "policy.safetensors"), "equal": False,
              "per_z_retrained": {"p0": 11.0, "p1": 20.0, "history": 30.0}, "per_z_committed": {"p0": 10, "p1": 20,
                                                                                             "history": 30},
              "pooled_test_retrained": 61 / 3, "max_abs_difference": 1.0}
    (tmp_path / "retrain_cogol_s0.json").write_text(json.dumps(report))
    (run / "wall.json").write_text(json.dumps({"train_seconds": 12.5}))
    sel, policy, _ = ship.select_inventory(result, tmp_path, retrained=tmp_path)
    assert policy == run / "policy.safetensors" and sel["seed"] == 0 and sel["protocol"] == "v"
    assert (sel["reproduced"], sel["max_abs_difference"], sel["train_seconds"]) == (False, 1.0, 12.5)
    assert sel["pooled_test_profit"] == 20.0 and sel["pooled_test_profit_retrained"] == 61 / 3  # rank by the row
    (tmp_path / "retrain_cogol_s0.json").write_text(json.dumps({**report, "protocol": "other"}))
    with pytest.raises(SystemExit, match="not "):
        ship.select_inventory(result, tmp_path, retrained=tmp_path)


def test_the_tracking_rule_ships_the_protocols_own_median_run_whose_returns_it_reproduces(tmp_path):
    import shutil

    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import evaluate_policy
    from cogol_ros.learn.policy import Policy
    from lab.reproduce.runs import z_key
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    ship = _ship()
    protocol = {"eval_sets": ["test"], "eval_episodes": 1, "eval_seed": 3, "version": "v"}
    test_z = [z_key(z) for z in get_spec("tracking").z_set("test")]
    runs = []
    for algo in ship.ALGOS:
        cfg = TrainConfig(env="tracking", algo=algo, total_steps=300, num_envs=2, learning_starts=200,
                          vae_pretrain_steps=5, vae_updates_per_episode=1, num_offline_per_z=2,
                          sac=SACConfig(hidden=(16, 16), batch_size=16))
        path = Trainer(cfg, tmp_path / "train" / algo).run(progress=False, tensorboard=False)
        res = evaluate_policy(Policy.load(path), "tracking", get_spec("tracking").z_set("test"), episodes=1, seed=3)
        true = {z_key(r["z"]): r["mean"] for r in res["per_z"]}
        # seeds ranked worst first by pooled test return: 3 (-2e6), 0 (-1e6), 1 (the real returns), 2 (+1e6)
        for seed, per_z in ((0, {z: -1e6 for z in test_z}), (1, true), (2, {z: 1e6 for z in test_z}),
                            (3, {z: -2e6 for z in test_z})):
            runs.append({"algo": algo, "seed": seed, "per_z": per_z})
        (tmp_path / "runs/tracking" / f"{algo}_s1").mkdir(parents=True)
        shutil.copyfile(path, tmp_path / "runs/tracking" / f"{algo}_s1/policy.safetensors")
    pair = {z: {"mean": 1.0} for z in test_z}
    result = {"experiment": "tracking", "protocol": protocol, "test_z": test_z, "runs": runs,
              "summary": {"seeds": 4, "paired": {"cogol-situational": {**pair, "0.5": {"mean": 2.0}}},
                          "paired_pooled": {"cogol-situational": {"test": {"mean": 1.0}}}}}
    sel, policies = ship.select_tracking(result, tmp_path)
    for algo in ship.ALGOS:  # 4 seeds: rank 3 of 4 is seed 1, the one whose file is there
        assert sel["algos"][algo]["seed"] == 1 and sel["algos"][algo]["rank"] == "3 of 4 (worst first)"
        assert policies[algo] == tmp_path / "runs/tracking" / f"{algo}_s1/policy.safetensors"
    assert set(sel["paired"]) == set(test_z) and sel["protocol"] == "v"  # the test z only
    # a run whose file gives other returns than the result records, a file of another algo: refused
    wrong = json.loads(json.dumps(result))
    next(r for r in wrong["runs"] if r["algo"] == "cogol" and r["seed"] == 1)["per_z"][test_z[0]] += 1e-9
    with pytest.raises(SystemExit, match="not the protocol's"):
        ship.select_tracking(wrong, tmp_path)
    # a retrained seed (the protocol's runs not kept) is shipped with its returns beside the row and their difference
    (tmp_path / "runs/tracking/cogol_s1/wall.json").write_text(json.dumps({"train_seconds": 7.0}))
    sel, _ = ship.select_tracking(wrong, tmp_path, retrained=tmp_path)
    cogol, situational = sel["algos"]["cogol"], sel["algos"]["situational"]
    assert (cogol["reproduced"], cogol["train_seconds"], situational["reproduced"]) == (False, 7.0, True)
    assert 0 < cogol["max_abs_difference"] < 1e-8 and situational["max_abs_difference"] == 0
    assert cogol["per_z_protocol"][test_z[0]] == cogol["per_z"][test_z[0]] + 1e-9
    assert situational["source"].startswith("retrained") and "source" in cogol
    shutil.copyfile(policies["situational"], policies["cogol"])
    with pytest.raises(SystemExit, match="a 'situational' policy, not 'cogol'"):
        ship.select_tracking(result, tmp_path)


def _retrain():
    spec = importlib.util.spec_from_file_location("retrain_run", ROOT / "lab/scripts/retrain_run.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_retrain_script_rebuilds_every_committed_headline_runs_config(tmp_path):
    """lab/scripts/retrain_run.py trains a seed again only with the config its committed run result stores: the
    protocol as written, its KL rule and its committed tuning result give exactly that config for every run of the
    tracking and inventory headline protocols (the inventory one with its data written as `cogol reproduce` writes
    them); a config that differs is refused before anything trains."""
    from dataclasses import asdict

    from lab.reproduce.runs import _eval_settings, _same_config, train_config

    retrain = _retrain()
    for name, version in (("tracking", "confirmatory"), ("inventory", "6-confirmatory")):
        figures = ROOT / "lab/results" / name / version
        exp = retrain.committed_protocol(name, version, figures)
        if name == "inventory":
            exp, held_out = retrain.inventory_data(exp, figures, tmp_path)
            assert len(held_out) == exp.history_episodes - exp.history_episodes // 2
        d = asdict(exp)
        for algo in exp.algos:
            for seed in exp.seeds:
                stored = json.loads((figures / "run_results" / exp.env / f"{algo}_s{seed}.json").read_text())
                assert _same_config(train_config(algo, seed, d), stored["config"]), (name, algo, seed)
                assert stored["eval"] == _eval_settings(d)
    with pytest.raises(SystemExit, match="not the committed run's; nothing trained"):  # seed 3's config, seed 4's row
        bad = tmp_path / "results"
        shutil_copy_tree(ROOT / "lab/results/tracking/confirmatory", bad, "cogol_s3.json", "cogol_s4.json")
        retrain.main(["tracking", "confirmatory", "cogol", "3", "--results", str(bad), "--out", str(tmp_path / "o")])


def shutil_copy_tree(src: Path, dst: Path, swap_from: str, swap_to: str) -> None:
    """A copy of a committed protocol folder (its JSON files) where run result `swap_from` holds `swap_to`'s."""
    import shutil

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.png"))
    runs = dst / "run_results" / "tracking"
    (runs / swap_from).write_text((runs / swap_to).read_text())
