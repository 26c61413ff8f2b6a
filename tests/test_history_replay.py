"""`cogol backtest` of lost-sales models and rules on a raw history: the plant replay, KPIs, the JSON summary and
its one-line errors."""
import json

import numpy as np
import pytest
from helpers import write_history

from cogol_ros import cli
from cogol_ros.inventory.history_replay import Economics, replay_demand

ASSETS = "cogol_ros/assets"


def test_backtest_lost_sales_models_on_a_rawwrite_history(tmp_path, capsys):
    rng = np.random.default_rng(0)
    path = write_history(tmp_path / "h.csv", {"fast": rng.poisson(300, 160), "slow": rng.poisson(2, 160)})
    out = tmp_path / "r.json"
    rc = cli.main(["backtest", path, f"{ASSETS}/lost_sales_estimated.json", f"{ASSETS}/lost_sales_online.json",
                   "--lead-time", "3", "--penalty", "9", "--holding-cost", "1", "--json", str(out)])
    assert rc == 0
    doc = json.loads(out.read_text())
    s = doc["summary"]
    assert s["reference"] == "lost_sales_estimated"
    assert set(s["policies"]) == {"lost_sales_estimated", "lost_sales_online"}
    for r in s["policies"].values():
        assert r["kind"] == "rule" and 0 <= r["fill_rate"] <= 1 and np.isfinite(r["profit_per_period"])
    assert set(s["paired"]) == {"lost_sales_online"} and s["paired"]["lost_sales_online"]["unit"] == "sku"
    assert doc["economics"] == {"lead_time": 3, "holding_cost": 1.0, "penalty": 9.0, "warmup": 28}
    # the online KM rule orders at most 60 a period (its file's max_order): a SKU at 300 a day starves under it
    per = doc["policies"]
    assert per["lost_sales_estimated"]["per_sku"]["fast"]["fill_rate"] > 0.9
    assert per["lost_sales_online"]["per_sku"]["fast"]["fill_rate"] < 0.25
    assert "lost_sales_estimated" in capsys.readouterr().out


def test_profit_is_what_the_plant_counts(tmp_path):
    path = write_history(tmp_path / "h.csv", {"a": np.full(60, 5.0)})
    out = tmp_path / "r.json"
    assert cli.main(["backtest", path, f"{ASSETS}/lost_sales_estimated.json", "--lead-time", "0", "--warmup", "30",
                     "--penalty", "2", "--holding-cost", "0.5", "--json", str(out)]) == 0
    r = json.loads(out.read_text())["policies"]["lost_sales_estimated"]
    k = r["per_sku"]["a"]
    sold = r["fill_rate"] * 5.0
    assert r["profit_per_period"] == pytest.approx(2 * sold - 0.5 * k["mean_on_hand"], rel=1e-9)


def test_sold_out_days_are_imputed_above_their_sales():
    q = np.array([[10.0], [10.0], [10.0], [4.0], [10.0]])
    flags = np.array([[False], [False], [False], [True], [False]])
    demand, imputed, rounded = replay_demand(q, flags)
    assert imputed == 1 and demand.shape == (1, 5)
    assert demand[0, 3] >= 4 and list(demand[0, [0, 1, 2, 4]]) == [10, 10, 10, 10]


@pytest.mark.parametrize("args,message", [
    (["--lead-time", "31"], "--lead-time must be an integer in 0..30"),
    (["--penalty", "0"], "--penalty must be a finite number > 0"),
    (["--holding-cost", "-1"], "--holding-cost must be a finite number > 0"),
])
def test_bad_arguments_one_line(tmp_path, capsys, args, message):
    path = write_history(tmp_path / "h.csv", {"a": np.full(40, 3.0)})
    assert cli.main(["backtest", path, f"{ASSETS}/lost_sales_estimated.json", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_one_plant_at_a_time_and_known_files(tmp_path, capsys):
    path = write_history(tmp_path / "h.csv", {"a": np.full(40, 3.0)})
    assert cli.main(["backtest", path, f"{ASSETS}/lost_sales_estimated.json", f"{ASSETS}/inventory_ewma.json"]) == 2
    assert "one plant at a time" in capsys.readouterr().err
    (tmp_path / "x.txt").write_text("x")
    assert cli.main(["backtest", path, str(tmp_path / "x.txt")]) == 2
    assert "policy checkpoint (.safetensors) or a rule file (.json)" in capsys.readouterr().err


def test_economics_defaults_documented():
    e = Economics()
    assert (e.lead_time, e.holding_cost, e.penalty) == (2, 0.05, 0.6)
