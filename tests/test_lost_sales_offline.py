"""The paper's offline setting on the lost-sales benchmark, on a tiny configuration of the same code paths."""
import json

import numpy as np
import pytest

from cogol_ros.inventory.hindsight_po import HindsightPolicy
from cogol_ros.inventory.lost_sales_benchmark import instance
from cogol_ros.inventory.lost_sales_rules import simulate_cbs
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, run_online_cbs
from lab.reproduce import lost_sales_offline as lso
from lab.reproduce.experiments import EXPERIMENTS

ONLINE = OnlineCBSConfig(paths=2, sim_periods=40, sim_warmup=10, first_rounds=2, rounds=1, retune_at=(10, 20))
TINY = dict(offline_periods=12, trajectories=4, horizons=(10, 20), instances=("p5-L1-poisson", "p10-L3-geometric"),
            online=ONLINE)


def test_the_recorded_offline_sales_are_censored_demand_and_the_situations_an_agent_sees():
    inst = instance("p10-L3-geometric")
    offline, demand = lso.demand_matrices(inst, lso.LostSalesOfflineExperiment(**TINY))
    assert offline.shape == (4, 12) and demand.shape == (4, 20)
    sales, flags, situations = lso.recorded_sales(inst, offline)
    assert np.all(sales <= offline) and np.array_equal(sales[~flags], offline[~flags])  # demand seen unless out
    assert situations.shape == (4, 13, 4) and np.all(situations[:, 0, :2] == [0.0, 1.0])
    assert np.array_equal(situations[:, 1:, 0], sales) and np.array_equal(situations[:, 1:, 1], flags)


def test_an_offline_history_starts_the_online_rule_tuned_and_feeds_the_hindsight_policys_statistics():
    inst = instance("p10-L3-geometric")
    offline, demand = lso.demand_matrices(inst, lso.LostSalesOfflineExperiment(**TINY))
    sales, flags, situations = lso.recorded_sales(inst, offline)
    cold = run_online_cbs(demand, inst.lead_time, inst.holding, inst.penalty, (20,), ONLINE)
    warm = run_online_cbs(demand, inst.lead_time, inst.holding, inst.penalty, (20,), ONLINE, history=(sales, flags))
    assert np.all(cold.orders[:, 0] == ONLINE.initial_demand)  # the prior's CBS: 12 up to (L + 1) 12
    assert not np.array_equal(warm.orders[:, :10], cold.orders[:, :10])  # tuned on the history before ordering
    with pytest.raises(ValueError, match="history"):
        run_online_cbs(demand, inst.lead_time, inst.holding, inst.penalty, (20,), ONLINE, history=(sales, flags[:2]))
    policy = HindsightPolicy.load(lso.LostSalesOfflineExperiment().policy)
    fed = policy.with_streams(4)
    fed.reset()
    for t in range(situations.shape[1]):
        fed.update_belief(situations[:, t])
    assert np.array_equal(fed.history.km.num_events, (~flags).sum(1))  # every uncensored offline period counted


def test_the_protocol_scores_each_row_paired_and_resumes_from_its_instance_files(tmp_path, monkeypatch):
    exp = lso.LostSalesOfflineExperiment(**TINY)
    result = lso.run_lost_sales_offline(tmp_path, exp)
    assert set(result["per_instance"]) == set(TINY["instances"])
    inst = instance("p10-L3-geometric")
    cell = result["per_instance"][inst.id]["profit"]["20"]
    _, demand = lso.demand_matrices(inst, exp)
    tuned = json.loads((lso.Path(exp.rules_dir) / "instances" / f"{inst.id}.json").read_text())["result"]["tuned"]
    cbs = simulate_cbs(demand, inst.lead_time, inst.holding, inst.penalty, [tuned["capped_base_stock"]["level"]],
                       [tuned["capped_base_stock"]["cap"]], horizons=(20,))
    assert cell["cbs-true"] == pytest.approx(cbs.profit_prefix[20][0].mean())
    for a, b in lso.PAIRS:
        assert cell[f"{a}-{b}"] == pytest.approx(cell[a] - cell[b])
    pairs = result["summary"]["paired_over_instances"]
    assert set(pairs) == {f"{a}-{b}" for a, b in lso.PAIRS} and set(pairs["hindsight-offline-cbs-offline"]) == {"10",
                                                                                                               "20"}
    assert (tmp_path / "lost-sales-offline.json").exists() and (tmp_path / "lost-sales-offline.png").exists()
    assert "| hindsight-offline-cbs-offline |" in lso.markdown_table(result)

    def fail(*a, **k):
        raise AssertionError("an instance scored under the same protocol was scored again")

    monkeypatch.setattr(lso, "evaluate_instance", fail)
    again = lso.run_lost_sales_offline(tmp_path, exp)
    assert again["per_instance"] == json.loads(json.dumps(result["per_instance"]))
    assert "lost-sales-offline" in EXPERIMENTS
