"""`cogol reproduce lost-sales` at CI size: the experiment's code path on tiny samples (lab.reproduce.lost_sales),
its summary block, its resume, and the published figures it is held against."""
import json

import pytest

from cogol_ros.inventory.lost_sales_benchmark import PUBLISHED_ONLINE
from lab.reproduce.lost_sales import Z95, LostSalesExperiment, run_lost_sales, summary

TINY = dict(instances=("p5-L1-poisson", "p10-L3-geometric"), trajectories=12, periods=300, warmup=20,
            tune_trajectories=6, horizons=(100, 200), myopic_trajectories=6, zipkin_check=False,
            online={"retune_at": (10, 40, 100), "paths": 2, "sim_periods": 60, "sim_warmup": 10})


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    out = tmp_path_factory.mktemp("lost-sales")
    return out, run_lost_sales(out, LostSalesExperiment(**TINY))


def test_writes_the_result_and_the_figure_with_the_summary_block(ran):
    out, result = ran
    saved = json.loads((out / "lost-sales.json").read_text())
    assert (out / "lost-sales.png").stat().st_size > 10_000
    s = saved["summary"]
    assert set(s["instances"]) == set(TINY["instances"])
    for iid, row in s["instances"].items():
        per = saved["per_instance"][iid]
        assert row["bs_cost"] == per["long_run_cost"]["base_stock"]["mean"]
        assert row["cbs_cost"] == per["long_run_cost"]["capped_base_stock"]["mean"]
        assert set(row["profit"]) == {"100", "200"}
        cell = row["profit"]["200"]
        assert cell["published_online"] == PUBLISHED_ONLINE[iid][200]
        assert {"cbs_true", "cbs_true_se", "online_rule", "online_rule_se", "bs_true"} <= set(cell)
    assert s["cells_above_published_policy"] == "online_rule" and s["cells"] == 2  # T = 100 has no published value
    recount = sum(int(r["profit"]["200"]["online_rule"] - Z95 * r["profit"]["200"]["online_rule_se"]
                      > r["profit"]["200"]["published_online"]) for r in s["instances"].values())
    assert s["cells_above_published"] == recount == s["cells_above_published_by_policy"]["online_rule"]
    assert "ted_reproduction" not in s  # only over all 16 instances


def test_each_instance_carries_its_rules_costs_and_paired_differences(ran):
    _, result = ran
    for iid, per in result["per_instance"].items():
        assert set(per["long_run_cost"]) == {"base_stock", "capped_base_stock", "constant_order", "myopic"}
        cbs = per["tuned"]["capped_base_stock"]
        assert cbs["level"] >= 0 and cbs["cap"] >= 0 and per["ted_levels"]
        for row in per["cold_start_profit"].values():
            assert row["online_minus_cbs"] == pytest.approx(row["online_rule"] - row["cbs_true"])
            assert row["online_minus_cbs_se"] < row["online_rule_se"] + row["cbs_true_se"]  # pairing helps


def test_a_rerun_resumes_from_the_saved_instances_and_a_new_protocol_does_not(ran, tmp_path):
    out, result = ran
    again = run_lost_sales(out, LostSalesExperiment(**TINY))
    assert again["per_instance"] == json.loads(json.dumps(result["per_instance"]))
    assert all(again["per_instance"][i]["wall_seconds"] == result["per_instance"][i]["wall_seconds"]
               for i in TINY["instances"])
    other = run_lost_sales(out, LostSalesExperiment(**{**TINY, "instances": TINY["instances"][:1], "seed": 5}))
    assert other["per_instance"][TINY["instances"][0]]["wall_seconds"] != \
        result["per_instance"][TINY["instances"][0]]["wall_seconds"]


def test_summary_counts_only_cells_whose_lower_bound_clears_the_published_value():
    row = {"cbs_true": 50.0, "cbs_true_se": 0.1, "bs_true": 40.0, "bs_true_se": 0.1, "online_minus_cbs": 0.0,
           "online_minus_cbs_se": 0.0, "published_online": 49.0}
    per = {"x": {"long_run_cost": {"base_stock": {"mean": 1.0}, "capped_base_stock": {"mean": 0.9}},
                 "cold_start_profit": {"200": {**row, "online_rule": 49.3, "online_rule_se": 0.1},
                                       "500": {**row, "online_rule": 49.01, "online_rule_se": 0.01}}}}
    s = summary(per)
    assert s["cells_above_published"] == 1  # 49.3 - 1.96 x 0.1 > 49, but 49.01 - 1.96 x 0.01 < 49
    assert s["cells_above_published_by_policy"]["cbs_true"] == 2 and s["cells_above_published_by_policy"]["bs_true"] == 0


def test_bad_protocols_are_refused():
    with pytest.raises(ValueError, match="unknown lost-sales instance"):
        LostSalesExperiment(instances=("p5-L2-poisson",))
    with pytest.raises(ValueError, match="warmup"):
        LostSalesExperiment(periods=10, warmup=10)
    with pytest.raises(TypeError):
        LostSalesExperiment(online={"no_such_field": 1})


def test_the_docs_tables_come_from_the_result(ran):
    from lab.reproduce.lost_sales import markdown_tables

    _, result = ran
    text = markdown_tables(result)
    assert text.count("| p5-L1-poisson |") == 1 + 2  # one cost row, one profit row per horizon
    cost = result["per_instance"]["p10-L3-geometric"]["long_run_cost"]["capped_base_stock"]["mean"]
    assert f"{cost:.3f}" in text
