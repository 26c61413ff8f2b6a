"""The scale-free hindsight learner: its history family, a resumable run, and the deployed policy acting at any
scale and lead time through the agent loader."""
import numpy as np
from helpers import write_history

from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file
from cogol_ros.inventory.history_replay import Economics, replay
from cogol_ros.inventory.scaled_hindsight import HistoryFamily, ScaledHindsightConfig, run_episode, train
from cogol_ros.inventory.scaled_hindsight import make_net


def test_family_covers_the_scales_and_shapes():
    d = HistoryFamily().sample(400, 200, np.random.default_rng(0))
    means = d["rate"].mean(-1)
    assert means.min() < 0.2 and means.max() > 2000  # slow movers to fast ones
    assert d["lead_time"].min() == 0 and d["lead_time"].max() == 30
    assert np.issubdtype(d["demand"].dtype, np.integer) and np.all(d["demand"] >= 0)
    assert np.mean(d["prior"] == 12.0) > 0.2


def test_a_gradient_step_lowers_the_cost_on_the_same_demand():
    import torch

    torch.manual_seed(0)
    cfg = ScaledHindsightConfig(envs=16, episode_length=60, window=20, lr=1e-2)
    net = make_net(cfg.hidden)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    before = run_episode(net, cfg, np.random.default_rng(5))
    for _ in range(8):
        run_episode(net, cfg, np.random.default_rng(5), opt)
    assert run_episode(net, cfg, np.random.default_rng(5)) < before


def test_train_resume_and_deploy_at_any_scale(tmp_path):
    cfg = ScaledHindsightConfig(episodes=2, envs=8, episode_length=40, window=20, save_every=1)
    path = train(cfg, tmp_path / "run", progress=False)
    assert train(cfg, tmp_path / "run", progress=False) == path  # a finished run returns at once
    assert is_agent_file(path)
    agent = load_agent_file(path)
    assert agent.meta["algo"] == "scaled-hindsight" and agent.spec.state_dim == 33
    rng = np.random.default_rng(1)
    for mean, lead in ((0.05, 0), (40.0, 12), (8000.0, 30)):
        demand = rng.poisson(mean, (3, 120))
        run = replay(agent, demand, Economics(lead_time=lead, holding_cost=1.0, penalty=9.0, warmup=0))
        assert np.all(np.isfinite(run["profit"])) and np.all(run["ordered"] >= 0)
        if mean > 12:  # above the prior of 12 every period sells out at first: what it orders must grow
            assert run["ordered"][:, -20:].mean() > 1.5 * run["ordered"][:, 1:21].mean()


def test_cogol_adapt_fine_tunes_on_the_history_offline(tmp_path, capsys):
    import datetime as dt
    import json

    from cogol_ros import cli

    cfg = ScaledHindsightConfig(episodes=1, envs=8, episode_length=40, window=20)
    model = train(cfg, tmp_path / "run", progress=False)
    rng = np.random.default_rng(2)
    path = write_history(tmp_path / "h.csv", {"a": rng.poisson(400, 90), "b": rng.poisson(3, 90)},
                         start=dt.date(2025, 3, 1))
    out = tmp_path / "adapted.safetensors"
    assert cli.main(["adapt", str(path), str(model), "--out", str(out), "--episodes", "2", "--lead-time", "4",
                     "--until", "2025-04-30"]) == 0
    assert "wrote" in capsys.readouterr().out
    adapted = load_agent_file(out)
    base = load_agent_file(model)
    moved = [not np.allclose(a.detach().numpy(), b.detach().numpy())
             for a, b in zip(adapted.net.parameters(), base.net.parameters())]
    assert any(moved)  # fine-tuned, and the shipped file is untouched (it loads as it was)
    # the adapted model backtests like any other
    js = tmp_path / "bt.json"
    assert cli.main(["backtest", str(path), str(model), str(out), "--lead-time", "4", "--json", str(js)]) == 0
    assert set(json.loads(js.read_text())["summary"]["policies"]) == {"policy", "adapted"}
    # bad arguments: one line each
    assert cli.main(["adapt", str(path), "cogol_ros/assets/lost_sales_estimated.json", "--out", str(out)]) == 2
    assert cli.main(["adapt", str(path), str(model), "--out", str(out), "--until", "March"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "scaled-hindsight-policy" in err[0] and "YYYY-MM-DD" in err[1]


def test_a_stationary_share_draws_benchmark_like_paths_and_a_share_of_zero_changes_nothing():
    import numpy as np
    from cogol_ros.inventory.scaled_hindsight import HistoryFamily

    base = HistoryFamily().sample(64, 50, np.random.default_rng(3))
    zero = HistoryFamily(stationary_probability=0.0).sample(64, 50, np.random.default_rng(3))
    assert all(np.array_equal(base[k], zero[k]) for k in base)
    steady = HistoryFamily(stationary_probability=1.0).sample(400, 50, np.random.default_rng(3))
    rate = steady["rate"]
    assert np.all(rate == rate[:, :1])  # no profile, shift, trend or promotion
    assert 4.0 <= rate.min() and rate.max() <= 20.0
    assert steady["lead_time"].min() >= 0 and steady["lead_time"].max() <= 10
    assert 2.0 <= steady["penalty"].min() and steady["penalty"].max() <= 20.0
    over = steady["demand"].var(1).mean() / steady["demand"].mean(1).mean()
    assert over > 2.0  # negative binomial paths as dispersed as geometric among them


def test_the_stationary_paths_span_the_means_and_lead_times_given():
    import pytest

    n, length = 400, 60
    default = HistoryFamily(stationary_probability=1.0).sample(n, length, np.random.default_rng(3))
    spelled = HistoryFamily(stationary_probability=1.0, stationary_means=(4.0, 20.0),
                            stationary_lead_times=(0, 10)).sample(n, length, np.random.default_rng(3))
    assert all(np.array_equal(default[k], spelled[k]) for k in default)  # the defaults are the benchmark family's
    means = default["rate"][:, 0]
    assert means.min() >= 4.0 and means.max() <= 20.0 and default["lead_time"].max() <= 10
    wide = HistoryFamily(stationary_probability=1.0, stationary_means=(0.5, 10000.0),
                         stationary_lead_times=(0, 30)).sample(n, length, np.random.default_rng(3))
    means = wide["rate"][:, 0]
    assert means.min() < 1.0 and means.max() > 3000.0 and np.all(wide["rate"] == means[:, None])  # steady
    assert wide["lead_time"].max() > 20 and wide["lead_time"].min() >= 0
    mixed = HistoryFamily(stationary_probability=1.0, stationary_means=(0.5, 10000.0), stationary_lead_times=(0, 30),
                          stationary_wide_share=0.35).sample(n, length, np.random.default_rng(3))
    means = mixed["rate"][:, 0]
    benchmark = (means >= 4.0) & (means <= 20.0) & (mixed["lead_time"] <= 10)
    assert 0.6 < benchmark.mean() < 0.8 and means.max() > 3000.0  # about 65% kept at the benchmark family's ranges
    with pytest.raises(ValueError, match="stationary_wide_share must be in"):
        HistoryFamily(stationary_wide_share=1.5)
    with pytest.raises(ValueError, match="stationary_means must be 0 < lo <= hi"):
        HistoryFamily(stationary_means=(0.0, 5.0))
    with pytest.raises(ValueError, match="stationary_lead_times must be integers 0 <= lo <= hi <= 30"):
        HistoryFamily(stationary_lead_times=(0, 31))
