"""lab/scripts/adapt_confirmatory.py on a tiny protocol: the adapt-then-backtest path per warehouse, the metric and
the claims' tests; and the refusal to run a protocol that is not committed as it is."""
import json
from pathlib import Path

import pytest
from helpers import refuses_an_uncommitted_copy, run_protocol

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = "lab/scripts/adapt_confirmatory.py"


@pytest.mark.timeout(300)
def test_a_tiny_protocol_adapts_backtests_and_tests_its_claims(tmp_path):
    protocol = json.loads((ROOT / "lab/results/lost-sales-scale/adapt-confirmatory/protocol.json").read_text())
    protocol["targets"]["generated"].update(warehouses=1, skus=3)
    del protocol["targets"]["csv"]
    protocol["episodes"] = 1
    r = run_protocol(SCRIPT, protocol, tmp_path, name="protocol.json")
    assert set(r["per_target"]) == {"W1"} and set(r["per_target"]["W1"]) == {"shipped", "adapted", "rule"}
    n = len(r["series"])
    assert n + len(r["left_out_no_demand"]) == 3 and n >= 2
    assert [c["name"] for c in r["claims"]] == [c["name"] for c in protocol["claims"]]
    for c in r["claims"]:
        a, b = r["share_of_max_profit"][c["a"]], r["share_of_max_profit"][c["b"]]
        assert c["diffs"] == pytest.approx([x - y for x, y in zip(a, b)])
        assert c["mean"] == pytest.approx(sum(c["diffs"]) / n)
        assert c["p_holm"] >= c["p"]
        assert c["holds"] == (c["mean"] > 0 and c["ci95"][0] > 0 and c["ci95_bootstrap"][0] > 0 and c["p_holm"] < 0.05)
    shipped = r["per_target"]["W1"]["shipped"]
    sku = r["series"][0].split("/", 1)[1]
    want = shipped[sku]["profit_per_period"] / (protocol["economics"]["penalty"] * shipped[sku]["demand"] / 365)
    assert r["share_of_max_profit"]["shipped"][0] == pytest.approx(want)


def test_an_uncommitted_protocol_is_refused_before_anything_runs(tmp_path):
    protocol = ROOT / "lab/results/lost-sales-scale/adapt-confirmatory/protocol.json"
    assert "commit the protocol as it is" in refuses_an_uncommitted_copy(SCRIPT, protocol, tmp_path)
