"""The hindsight learner (cogol_ros.inventory.hindsight_po): its differentiable plant is the benchmark's, its history
statistics are the Kaplan-Meier estimate of what was observed, it learns, resumes and acts through the
benchmark's evaluation."""
import json

import numpy as np
import pytest
import torch

from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.inventory.kaplan_meier import KaplanMeier
from cogol_ros.inventory.lost_sales_benchmark import instance
from cogol_ros.inventory.hindsight_po import (HISTORY_FEATURES, CensoredHistory, HindsightConfig, HindsightPolicy,
                                          LevelCapNet, TorchPlant, order_of, run_episode, train_hindsight)
from lab.reproduce.lost_sales_learned import run_policy

TINY = {"episodes": 3, "envs": 8, "episode_length": 30, "window": 10, "hidden": (8,), "support": 64,
        "save_every": 1, "belief": False}


def test_the_torch_plant_is_the_benchmarks_plant_and_differentiates_the_orders():
    rng = np.random.default_rng(0)
    n = 40
    lead, penalty = rng.integers(0, 11, n), rng.uniform(2, 20, n)
    ours, theirs = TorchPlant(lead, penalty, np.ones(n), 10), LostSalesBatch(n, lead, penalty, 1.0, 10)
    for _ in range(60):
        q, d = rng.integers(0, 30, n), rng.poisson(10, n)
        cost, sales, stockout = ours.step(torch.tensor(q, dtype=torch.float32), torch.tensor(d, dtype=torch.float32))
        out = theirs.step(q, d)
        np.testing.assert_allclose(cost.numpy(), out.cost, atol=1e-3)
        np.testing.assert_array_equal(sales.numpy(), out.sales)
        np.testing.assert_array_equal(stockout.numpy(), out.stockout)
        np.testing.assert_allclose(ours.state(), theirs.features())
    # more stock on the shelf costs h per unit held and saves p per unit not lost: the gradient says so
    plant = TorchPlant(np.array([0]), np.array([5.0]), np.array([1.0]), 10)
    q = torch.tensor([4.0], requires_grad=True)
    cost, _, _ = plant.step(q, torch.tensor([10.0]))
    cost.sum().backward()
    assert q.grad.item() == pytest.approx(-5.0)


def test_orders_are_capped_base_stock_units_with_the_unrounded_gradient():
    level = torch.tensor([30.4, 10.0, 50.0], requires_grad=True)
    cap = torch.tensor([100.0, 100.0, 7.6])
    q = order_of(level, cap, torch.tensor([20.0, 15.0, 0.0]), max_order=60)
    assert q.tolist() == [10.0, 0.0, 8.0]
    q.sum().backward()
    assert level.grad.tolist() == [1.0, 0.0, 0.0]


def test_the_history_is_the_kaplan_meier_estimate_of_the_played_periods_only():
    hist = CensoredHistory(2, 64, prior_demand=12.0)
    km = KaplanMeier(2, 64)
    start = np.array([[0.0, 1.0, 1.0, 0.0], [0.0, 1.0, 3.0, 0.0]])
    hist.observe(start)  # a cold start's situation: no period was played
    feats, m = hist.features(start, np.array([2, 2]))
    assert feats.shape == (2, HISTORY_FEATURES) and m.tolist() == [12.0, 12.0]
    assert km.num_events.tolist() == hist.km.num_events.tolist() == [0, 0]
    rng = np.random.default_rng(1)
    for t in range(1, 40):
        sales, flag = rng.integers(0, 20, 2), rng.random(2) < 0.3
        c = np.column_stack([sales, flag, [1, 3], [t % 1, t % 3]]).astype(float)
        hist.observe(c)
        km.add(sales, flag)
    feats, m = hist.features(c, np.array([2, 2]))
    np.testing.assert_allclose(m, np.maximum(km.pmf() @ np.arange(64), 0.5))
    assert hist.phase_count[1, :3].tolist() == [13, 13, 13] and hist.phase_count[0].sum() == 39
    with pytest.raises(ValueError, match="finite"):
        hist.observe(np.full((2, 4), np.nan))
    hist.reset([0])
    assert hist.km.num_events[0] == 0 and hist.km.num_events[1] > 0 and not hist.started[0]


def test_training_lowers_the_cost_of_a_batch_it_never_trained_on():
    torch.manual_seed(0)
    cfg = HindsightConfig(**{**TINY, "envs": 64, "episode_length": 100, "window": 25, "hidden": (16,)})
    net = LevelCapNet(3 + HISTORY_FEATURES, cfg.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    held_out = lambda: run_episode(net, None, cfg, np.random.default_rng(99))  # noqa: E731
    before = held_out()
    for ep in range(8):
        run_episode(net, None, cfg, np.random.default_rng([0, ep]), opt)
    assert held_out() < 0.95 * before


def test_a_tiny_run_resumes_to_the_same_network_and_acts_through_the_benchmarks_evaluation(tmp_path, monkeypatch):
    import cogol_ros.inventory.hindsight_po as hpo

    cfg = HindsightConfig(**TINY)
    path = train_hindsight(cfg, tmp_path / "whole", progress=False)
    log = json.loads((tmp_path / "whole" / "train.json").read_text())
    assert [h["episode"] for h in log["history"]] == [0, 1, 2]
    before = path.stat().st_mtime_ns
    assert train_hindsight(cfg, tmp_path / "whole", progress=False).stat().st_mtime_ns == before  # done
    # a run cut during its third episode resumes from its second: the network of the uninterrupted run
    calls, real = [], hpo.run_episode

    def cut(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(hpo, "run_episode", cut)
    with pytest.raises(KeyboardInterrupt):
        train_hindsight(cfg, tmp_path / "cut", progress=False)
    monkeypatch.setattr(hpo, "run_episode", real)
    resumed = HindsightPolicy.load(train_hindsight(cfg, tmp_path / "cut", progress=False))
    whole = HindsightPolicy.load(path)
    for a, b in zip(whole.net.state_dict().values(), resumed.net.state_dict().values()):
        torch.testing.assert_close(a, b)
    inst = instance("p10-L3-poisson")
    d = inst.demand.sample((5, 60), np.random.default_rng(0))
    got = run_policy(whole, inst, d, {"observation": "censored"}, (30, 60))
    assert got["profit_prefix"][60].shape == (5,) and np.all(np.isfinite(got["profit_prefix"][60]))


def test_the_policy_orders_up_to_its_level_within_its_cap_and_loads_with_its_belief(tmp_path):
    cfg = HindsightConfig(**{**TINY, "episodes": 1, "belief": True,
                             "belief_settings": {"vae": {"decoder_target": "level", "hidden": 8},
                                                 "vae_sequences": 4, "vae_length": 20, "vae_steps": 2}})
    policy = HindsightPolicy.load(train_hindsight(cfg, tmp_path, progress=False), num_streams=3)
    assert (tmp_path / "belief.safetensors").exists() and policy.beliefs is not None
    s = np.zeros((3, 13))
    s[:, 10:] = [3, 10, 1]
    s[:, 0] = [0, 30, 500]
    c = np.tile([0.0, 1.0, 1.0, 0.0], (3, 1))
    level, cap = policy.with_streams(3).parameters(s, c)
    q = policy.step(s, c)[:, 0]
    np.testing.assert_array_equal(q, np.rint(np.clip(np.minimum(np.maximum(level - s[:, 0], 0), cap), 0, 60)))
    assert q[2] == 0.0  # far above its level: no order
    with pytest.raises(ValueError, match="belief_settings"):
        HindsightConfig(belief_settings={"epochs": 3})


def test_the_training_distribution_check_scores_cbs_as_the_rules_simulator_and_writes_its_entry(tmp_path):
    import importlib.util
    from pathlib import Path

    from cogol_ros.inventory.lost_sales_rules import simulate_cbs

    spec = importlib.util.spec_from_file_location("hindsight_check", Path(__file__).resolve().parents[1] / "lab" / "scripts" /
                                                  "hindsight_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    inst = instance("p5-L3-geometric")
    d = inst.demand.sample((6, 80), np.random.default_rng(2))
    prefix, cost = mod.run((np.array([45]), np.array([9])), d, 3, 5.0, 1.0, (40, 80), warmup=20)
    sim = simulate_cbs(d, 3, 1.0, 5.0, [45], [9], 0, (40, 80))
    np.testing.assert_allclose(prefix[80], sim.profit_prefix[80][0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cost, simulate_cbs(d, 3, 1.0, 5.0, [45], [9], 20).cost[0], rtol=1e-12)
    path = train_hindsight(HindsightConfig(**{**TINY, "episodes": 1}), tmp_path / "run", progress=False)
    assert mod.main(["--policy", str(path), "--name", "tiny", "--out", str(tmp_path / "check"), "--problems", "1",
                     "--trajectories", "3", "--periods", "200"]) == 0
    doc = json.loads((tmp_path / "check" / "hindsight_check.json").read_text())
    assert set(doc) == {"tiny"} and len(doc["tiny"]["problems"]) == 1
    mean = doc["tiny"]["mean"]
    assert np.isfinite(mean["long_run_cost_relative"]) and set(mean["profit_relative"]) == {"200"}
