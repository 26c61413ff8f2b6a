"""Backtesting on a converted history (cogol_ros.inventory.backtest): exact replays, paired differences, per-SKU
KPIs, and the refusals."""
import datetime as dt

import numpy as np
import pytest

from cogol_ros.data.history import HistoryConfig, from_history
from cogol_ros.inventory.backtest import backtest, label, table
from cogol_ros.inventory.history_replay import paired
from cogol_ros.inventory.base_stock import evaluate_on_history
from cogol_ros.inventory.rules import make_rule

START = dt.date(2024, 1, 1)


def history(tmp_path, days=60, skus=("ice", "salt"), seed=0):
    rng = np.random.default_rng(seed)
    lines = ["date,sku,quantity"]
    for i in range(days):
        for j, s in enumerate(skus):
            lines.append(f"{START + dt.timedelta(days=i)},{s},{rng.poisson(8 + 6 * j)}")
    path = tmp_path / "h.csv"
    path.write_text("\n".join(lines) + "\n")
    return from_history(path, config=HistoryConfig(length=20))


def test_each_policy_replays_the_windows_exactly_and_differences_are_paired(tmp_path):
    h = history(tmp_path)
    kw = dict(h.env_kwargs)
    rules = {"current": make_rule("base-stock-tuned", {"S": 40.0}, kw),
             "capped": make_rule("capped-base-stock", {"S": 50.0, "cap": 20.0}, kw)}
    res = backtest(rules, h.data.sequences, h.skus, seed=3)
    assert res["windows"] == 3 and res["days_per_window"] == 20 and res["reference"] == "current"
    for name, rule in rules.items():
        exact = evaluate_on_history(rule.with_streams(3), h.data.sequences, seed=3, episode_length=20, **kw)
        np.testing.assert_allclose(res["policies"][name]["profit_per_window"], exact.episode_profit[0])
    cur, cap = (np.array(res["policies"][n]["profit_per_window"]) for n in ("current", "capped"))
    p = res["policies"]["capped"]["paired_vs_reference"]
    assert p["mean"] == pytest.approx((cap - cur).mean()) and res["policies"]["current"]["paired_vs_reference"] is None
    assert p["windows_better"] == int((cap > cur).sum())
    assert set(res["policies"]["current"]["per_sku"]) == {"ice", "salt"}
    assert "paired against current" in table(res)


def test_per_sku_kpis_count_that_skus_units():
    """A rule that never orders sells only the initial stock: each SKU's fill rate is its sales over its demand."""
    seqs = np.zeros((2, 10, 3))
    seqs[:, :, 0] = 5.0
    seqs[:, :, 1] = np.cos(2 * np.pi * np.arange(10) / 364)
    seqs[:, :, 2] = np.sin(2 * np.pi * np.arange(10) / 364)
    rule = make_rule("base-stock-tuned", {"S": 0.0}, {"num_skus": 1})
    res = backtest({"none": rule}, seqs, ("x",), seed=0)
    k = res["policies"]["none"]["per_sku"]["x"]
    assert k["demand"] == 100.0 and k["ordered"] == 0.0
    assert 0.0 < k["fill_rate"] < 1.0 and k["lost_units"] == pytest.approx(100.0 * (1 - k["fill_rate"]))


def test_policies_for_another_warehouse_are_refused(tmp_path):
    h = history(tmp_path)
    a = make_rule("base-stock-tuned", {"S": 40.0}, {**h.env_kwargs, "lead_time": 2})
    b = make_rule("base-stock-tuned", {"S": 40.0}, {**h.env_kwargs, "lead_time": 4})
    with pytest.raises(ValueError, match="another warehouse"):
        backtest({"a": a, "b": b}, h.data.sequences)
    three = make_rule("base-stock-tuned", {"S": 40.0}, {"num_skus": 3})  # (1-SKU files replay each SKU: below)
    with pytest.raises(ValueError, match="channels"):
        backtest({"three": three}, h.data.sequences)


def test_paired_statistics_and_labels():
    p = paired(np.array([1.0, 3.0, 2.0]))
    assert p["mean"] == 2.0 and p["se"] == pytest.approx(1 / np.sqrt(3)) and p["windows_better"] == 3
    assert p["ci95"][0] < 2.0 < p["ci95"][1]
    assert label("a/ewma.json", {"ewma"}) == "ewma-2" and label("b/policy.safetensors", set()) == "policy"


def test_the_backtest_verb_on_a_converted_file(tmp_path, capsys):
    import argparse
    import json

    from cogol_ros import data
    from cogol_ros.inventory.backtest import add_parser
    from cogol_ros.inventory.rules import save_rule

    h = history(tmp_path)
    data.save(h.data, tmp_path / "h.npz")
    save_rule(make_rule("base-stock-tuned", {"S": 40.0}, h.env_kwargs), tmp_path / "current.json")
    save_rule(make_rule("capped-base-stock", {"S": 50.0, "cap": 20.0}, h.env_kwargs), tmp_path / "capped.json")
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    a = parser.parse_args(["backtest", str(tmp_path / "h.npz"), str(tmp_path / "current.json"),
                           str(tmp_path / "capped.json"), "--sku", "ice", "--sku", "salt", "--json",
                           str(tmp_path / "bt.json")])
    assert a.func(a) == 0
    out = json.loads((tmp_path / "bt.json").read_text())
    assert out["reference"] == "current" and set(out["policies"]) == {"current", "capped"}
    assert out["skus"] == ["ice", "salt"] and "windows won" in capsys.readouterr().out
    direct = backtest({"current": make_rule("base-stock-tuned", {"S": 40.0}, h.env_kwargs)}, h.data.sequences)
    assert out["policies"]["current"]["profit_per_window"] == direct["policies"]["current"]["profit_per_window"]


def test_cogol_backtest_is_a_verb_of_the_cli(tmp_path, capsys):
    from cogol_ros import data
    from cogol_ros.cli import main
    from cogol_ros.inventory.rules import save_rule

    h = history(tmp_path)
    data.save(h.data, tmp_path / "h.npz")
    save_rule(make_rule("base-stock-tuned", {"S": 40.0}, h.env_kwargs), tmp_path / "current.json")
    assert main(["backtest", str(tmp_path / "h.npz"), str(tmp_path / "current.json")]) == 0
    assert "(reference)" in capsys.readouterr().out
    assert main(["backtest", str(tmp_path / "h.npz"), str(tmp_path / "missing.json")]) == 2


def test_one_sku_policies_replay_each_sku_of_a_warehouse_history(tmp_path):
    """1-SKU files (the seasonal rules and learners) on a 2-SKU history: every SKU is replayed, its KPIs are its own
    demand's, and a window's profit is the sum over its SKUs."""
    h = history(tmp_path)
    seqs = h.data.sequences
    rule = make_rule("base-stock-tuned", {"S": 30.0}, {})
    res = backtest({"one": rule}, seqs, h.skus, seed=3)
    per = res["policies"]["one"]["per_sku"]
    assert set(per) == {"ice", "salt"} and res["windows"] == len(seqs)
    for j, sku in enumerate(h.skus):
        assert per[sku]["demand"] == pytest.approx(seqs[:, :, j].sum())
    split = np.concatenate([seqs[:, :, [j, 2, 3]] for j in range(2)])
    each = evaluate_on_history(rule.with_streams(len(split)), split, seed=3, episode_length=20).episode_profit[0]
    np.testing.assert_allclose(res["policies"]["one"]["profit_per_window"], each.reshape(2, -1).sum(0))
    assert per["salt"]["fill_rate"] != per["ice"]["fill_rate"]  # each SKU its own stock and demand
