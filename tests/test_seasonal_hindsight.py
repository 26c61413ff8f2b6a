"""The hindsight learner on the seasonal warehouse's plant: its torch plant is the env's, its start is the EWMA rule,
it is scale-free, it trains, resumes and deploys through the agent loader, and it refuses bad input."""
import numpy as np
import pytest
import torch
from helpers import write_history

from cogol_ros.envs.inventory import InventoryVec
from cogol_ros.inventory import rules
from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file
from cogol_ros.inventory.seasonal_hindsight import (IN_DIM, DemandAverages, ResidualNet, SeasonalHindsightConfig,
                                                    SeasonalHindsightPolicy, SeasonalPlant, SeasonFamily, adapt,
                                                    run_episode, train)

Z = np.array([[20.0, 0.5, 28.0, 0.7, 0.3]])


def _episode(policy, num_envs=8, seed=3, lead_time=2, z=Z, scale=1.0, **kwargs):
    """Returns, orders and the demand of one env episode of `policy` (orders as actions)."""
    env = InventoryVec(num_envs=num_envs, z=np.repeat(z, num_envs, 0), autoreset=False, lead_time=lead_time,
                       action="order_quantity", max_order=1e9, **kwargs)
    obs, _ = env.reset(seed=seed)
    policy.reset()
    ret, orders, demand = np.zeros(num_envs), [], []
    for _ in range(env.episode_length):
        a = policy.step(obs["state"] * scale, obs["situation"] * np.r_[np.full(env.num_skus, scale), 1, 1]) / scale
        obs, r, _, _, info = env.step(a)
        ret += r
        orders.append(info["ordered"])
        demand.append(info["demand"])
    return ret, np.array(orders), np.array(demand)


def _untrained(theta0=1.12, **kwargs):
    cfg = SeasonalHindsightConfig(theta0=theta0)
    return SeasonalHindsightPolicy(ResidualNet(IN_DIM, cfg.hidden, theta0), cfg, **{"max_order": 1e9, **kwargs})


def test_its_start_is_the_ewma_order_up_to_rule():
    policy = _untrained(num_streams=8)
    rule = rules.make_rule("ewma-order-up-to", {"alpha": 0.4, "theta": 1.12}, {"action": "order_quantity",
                                                                                "max_order": 1e9}, 8)
    assert np.allclose(_episode(policy)[0], _episode(rule)[0], rtol=1e-6)


def test_the_torch_plant_is_the_env_plant():
    for lead in (1, 3):
        env = InventoryVec(num_envs=4, z=np.repeat(Z, 4, 0), autoreset=False, lead_time=lead,
                           action="order_quantity", max_order=1e9)
        obs, _ = env.reset(seed=1)
        s = obs["state"]
        drawn = {"lead_time": np.full(4, lead), "onhand": s[:, 0], "pipeline": np.pad(s[:, 1:], ((0, 0), (0, 30 - lead))),
                 "unit_cost": np.full(4, 0.6), "goodwill": np.full(4, 0.2), "holding": np.full(4, 0.05)}
        plant = SeasonalPlant(drawn)
        rng = np.random.default_rng(lead)
        for _ in range(30):
            q = rng.uniform(0, 40, (4, 1))
            d = obs["situation"][:, 0]
            obs, r, *_ = env.step(q)
            mine = plant.step(torch.as_tensor(q[:, 0], dtype=torch.float32), torch.as_tensor(d, dtype=torch.float32))
            assert np.allclose(mine.numpy(), r, rtol=1e-5, atol=1e-3)


def test_orders_are_scale_free():
    torch.manual_seed(0)
    cfg = SeasonalHindsightConfig(hidden=(16,))
    net = ResidualNet(IN_DIM, cfg.hidden, 1.12)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))  # a network that reads its inputs, not the start's zeros
    policy = SeasonalHindsightPolicy(net, cfg, num_streams=8, max_order=1e9)
    small, orders_small, _ = _episode(policy)
    large, orders_large, _ = _episode(policy, scale=1000.0)
    assert np.allclose(orders_small, orders_large, rtol=1e-4, atol=1e-6)
    assert not np.allclose(orders_small, _episode(_untrained(num_streams=8))[1])


def test_family_draws_the_env_economics_and_wider():
    d = SeasonFamily().sample(500, 100, np.random.default_rng(0))
    assert d["demand"].shape == (500, 100) and np.all(d["demand"] > 0)
    assert np.mean(d["lead_time"] == 2) > 0.45 and d["lead_time"].max() > 10
    assert d["level"].min() < 2 and d["level"].max() > 1000


def test_a_gradient_step_lowers_the_loss_on_the_same_paths():
    torch.manual_seed(0)
    cfg = SeasonalHindsightConfig(envs=32, episode_length=60, window=30, lr=1e-2)
    net = ResidualNet(IN_DIM, cfg.hidden, cfg.theta0)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    before = run_episode(net, cfg, np.random.default_rng(5))
    for _ in range(10):
        run_episode(net, cfg, np.random.default_rng(5), opt)
    assert run_episode(net, cfg, np.random.default_rng(5)) < before


def test_train_resume_load_and_k_skus(tmp_path):
    cfg = SeasonalHindsightConfig(episodes=2, envs=8, episode_length=40, window=20, save_every=1)
    path = train(cfg, tmp_path / "run", progress=False)
    assert train(cfg, tmp_path / "run", progress=False) == path  # a finished run returns at once
    assert is_agent_file(path)
    agent = load_agent_file(path, num_streams=4)
    assert agent.meta["algo"] == "seasonal-hindsight" and agent.meta["env_kwargs"]["action"] == "order_quantity"
    three = SeasonalHindsightPolicy.load(path, num_streams=4, num_skus=3, lead_time=4, max_order=1e9)
    ret, orders, _ = _episode(three, num_envs=4, lead_time=4, num_skus=3)
    assert orders.shape == (100, 4, 3) and np.all(np.isfinite(ret)) and np.all(orders >= 0)
    # each SKU is its own stream: a 3-SKU warehouse orders for each SKU what a 1-SKU one orders on its demand
    k3 = SeasonalHindsightPolicy.load(path, max_order=1e9, num_skus=3)
    k1 = SeasonalHindsightPolicy.load(path, max_order=1e9)
    orders = k3.step(np.zeros((1, 9)), np.array([[5.0, 50.0, 500.0, 1.0, 0.0]]))
    alone = [k1.with_streams(1).step(np.zeros((1, 3)), np.array([[d, 1.0, 0.0]]))[0, 0] for d in (5.0, 50.0, 500.0)]
    assert np.allclose(orders[0], alone) and orders[0, 2] > orders[0, 0]


def test_adapt_on_a_history_changes_the_policy_offline():
    policy = _untrained()
    rng = np.random.default_rng(0)
    demand = rng.gamma(4.0, 5.0, (2, 200))
    adapted, losses = adapt(policy, demand, np.arange(200), episodes=3, envs=8)
    assert len(losses) == 3 and all(np.isfinite(losses))
    x = torch.from_numpy(np.zeros((1, IN_DIM), dtype=np.float32))
    assert not torch.allclose(adapted.net(x), policy.net(x))


def test_bad_input_is_refused():
    policy = _untrained()
    with pytest.raises(ValueError, match="state must be finite"):
        policy.step(np.zeros((1, 5)), np.array([[5.0, 1.0, 0.0]]))
    with pytest.raises(ValueError, match="situation must be finite"):
        policy.step(np.zeros((1, 3)), np.array([[np.nan, 1.0, 0.0]]))
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        SeasonalHindsightConfig(episodes=0)


def test_averages_start_at_the_first_demand():
    avg = DemandAverages(2)
    avg.observe(np.array([3.0, 300.0]))
    assert np.allclose(avg.avg, [[3.0] * 4, [300.0] * 4]) and np.allclose(avg.base, [3.0, 300.0])


def test_with_cogols_belief_it_saves_whole_and_stays_scale_free(tmp_path):
    cfg = SeasonalHindsightConfig(episodes=1, envs=8, episode_length=30, window=15,
                                  belief="cogol_ros/assets/inventory_cogol.safetensors")
    path = train(cfg, tmp_path / "run", progress=False)
    agent = SeasonalHindsightPolicy.load(path, num_streams=8, max_order=1e9)
    assert agent.vae is not None and agent.net.net[0].in_features == IN_DIM + agent.vae.belief_dim
    with torch.no_grad():
        for p in agent.net.parameters():
            p.add_(0.3 * torch.randn_like(p))  # read the belief, not the start's zeros
    small, orders_small, _ = _episode(agent)
    _, orders_large, _ = _episode(agent, scale=1000.0)
    assert np.allclose(orders_small, orders_large, rtol=1e-4, atol=1e-6)
    agent.save(tmp_path / "again.safetensors")
    again = SeasonalHindsightPolicy.load(tmp_path / "again.safetensors", num_streams=8, max_order=1e9)
    assert np.allclose(_episode(again)[1], orders_small)


def test_cogol_adapt_and_backtest_a_seasonal_model_on_a_raw_history(tmp_path, capsys):
    import datetime as dt
    import json

    from cogol_ros import cli

    cfg = SeasonalHindsightConfig(episodes=1, envs=8, episode_length=40, window=20)
    model = train(cfg, tmp_path / "run", progress=False)
    rng = np.random.default_rng(2)
    path = write_history(tmp_path / "h.csv", {"a": rng.poisson(40 * (1.5 + np.sin(np.arange(260) / 20)))},
                         start=dt.date(2025, 1, 1))
    out = tmp_path / "adapted.safetensors"
    assert cli.main(["adapt", str(path), str(model), "--out", str(out), "--episodes", "2",
                     "--until", "2025-06-30"]) == 0
    assert "wrote" in capsys.readouterr().out
    adapted, base = load_agent_file(out), load_agent_file(model)
    assert any(not torch.allclose(a, b) for a, b in zip(adapted.net.parameters(), base.net.parameters()))
    assert adapted.economics == base.economics and adapted.lead_time == 2
    js = tmp_path / "bt.json"
    assert cli.main(["backtest", str(path), "cogol_ros/assets/inventory_ewma.json", str(model), str(out),
                     "--json", str(js)]) == 0
    summary = json.loads(js.read_text())["summary"]
    assert set(summary["policies"]) == {"inventory_ewma", "policy", "adapted"}
    assert summary["policies"]["adapted"]["kind"] == "learned"
    # the penalty is the margin (0.4) plus goodwill: below the margin is refused in one line
    assert cli.main(["adapt", str(path), str(model), "--out", str(out), "--penalty", "0.1"]) == 2
    assert "margin" in capsys.readouterr().err


@pytest.mark.timeout(300)
def test_cogol_up_runs_the_seasonal_learner_as_its_policy_node_and_equals_it_offline(tmp_path):
    import os
    import re
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cfg = SeasonalHindsightConfig(episodes=2, envs=8, episode_length=40, window=20)
    model = train(cfg, tmp_path / "run", progress=False)
    z = "30,0.8,364,0.8,0.4"
    env = {**os.environ, "ROS_DOMAIN_ID": "57"}
    proc = subprocess.run([str(root / ".venv/bin/cogol"), "up", str(model), "--z", z, "--episodes", "1",
                           "--namespace", "seasonal_up"], cwd=root, env=env,
                          capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (line,) = [m for m in re.findall(r"return (-?[0-9.]+) over 100 steps, 0 safe actions", proc.stdout)]
    agent = load_agent_file(model)
    sim = InventoryVec(num_envs=1, z=np.array([float(v) for v in z.split(",")]), autoreset=False,
                       **agent.meta["env_kwargs"])
    obs, _ = sim.reset(seed=0)
    agent.reset()
    ret = 0.0
    for _ in range(100):
        obs, r, *_ = sim.step(agent.step(obs["state"], obs["situation"]))
        ret += float(r[0])
    assert float(line) == pytest.approx(ret, abs=0.01)


def test_imagined_paths_follow_the_calendar_and_the_records_scale():
    from cogol_ros import data
    from cogol_ros.inventory.seasonal_hindsight import belief_vae, imagined_paths

    vae = belief_vae("cogol_ros/assets/inventory_cogol.safetensors")
    record = data.generate("inventory", np.array([[20.0, 0.5, 28.0, 0.7, 0.3]]), 4, seed=3).sequences
    demand, days = imagined_paths(vae, record, 32, 60, np.random.default_rng(0))
    assert demand.shape == days.shape == (32, 60) and np.all(demand >= 0) and np.all(np.isfinite(demand))
    assert np.all(np.diff(days, axis=1) % 364 == 1)
    assert 0.5 < demand.mean() / record[:, :, 0].mean() < 2.0  # the decoder imagines this warehouse's level
    again, _ = imagined_paths(vae, record, 32, 60, np.random.default_rng(0))
    assert np.array_equal(demand, again)
    with pytest.raises(ValueError, match="expected"):
        imagined_paths(vae, record[:, :, :2], 4, 10, np.random.default_rng(0))


@pytest.mark.timeout(300)
def test_the_adapt_check_scores_the_three_ways_on_a_target(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    model = train(SeasonalHindsightConfig(episodes=1, envs=8, episode_length=40, window=20), tmp_path / "run",
                  progress=False)
    proc = subprocess.run([sys.executable, "lab/scripts/seasonal_adapt_check.py", "--model", str(model), "--out",
                           str(tmp_path / "out"), "--episodes", "1", "--eval-episodes", "4", "--only", "history"],
                          cwd=root, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = json.loads((tmp_path / "out" / "seasonal_adapt_check.json").read_text())["targets"]
    assert list(rows) == ["history"] and set(rows["history"]["profit"]) == {"none", "plant", "imagined"}
    p = rows["history"]["paired"]["plant-none"]
    assert p["mean"] == pytest.approx(rows["history"]["profit"]["plant"] - rows["history"]["profit"]["none"])
