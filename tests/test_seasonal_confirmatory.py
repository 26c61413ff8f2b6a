"""lab/scripts/seasonal_confirmatory.py on a tiny protocol: the rules' rows, each arm per seed, the claims' pairing."""
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import refuses_an_uncommitted_copy, run_protocol

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "lab/results/inventory/seasonal-hindsight-confirmatory/protocol.json"


@pytest.mark.timeout(300)
def test_a_tiny_protocol_pairs_each_claim_per_seed(tmp_path):
    protocol = json.loads(PROTOCOL.read_text())
    protocol.update(seeds=[0, 1], eval_episodes=3, patterns=["5,0,7,0.1,0.05", "history"])
    for arm in protocol["arms"].values():
        arm.update(episodes=1, envs=8, episode_length=30, window=15)
    r = run_protocol("lab/scripts/seasonal_confirmatory.py", protocol, tmp_path)
    assert r["patterns"] == protocol["patterns"] and set(r["references"]) == {"ewma", "holt_winters", "told_z"}
    assert [c["name"] for c in r["claims"]] == [c["name"] for c in protocol["claims"]]
    for c in r["claims"]:
        a, b = r["pooled"][c["arm"]], r["pooled"][c["reference"]]
        b = b if isinstance(b, list) else [b] * len(a)
        assert c["diffs"] == pytest.approx([x - c.get("factor", 1.0) * y for x, y in zip(a, b)])
        assert c["n"] == 2 and c["p_holm"] >= c["p"]
    for rows in r["arms"].values():
        assert [row["seed"] for row in rows] == [0, 1]
        assert all(np.isfinite(list(row["profit"].values())).all() for row in rows)
    assert (tmp_path / "runs" / "learned-s1" / "policy.safetensors").is_file()


def test_the_script_refuses_an_uncommitted_protocol(tmp_path):
    assert "commit the protocol" in refuses_an_uncommitted_copy("lab/scripts/seasonal_confirmatory.py", PROTOCOL,
                                                                tmp_path)


@pytest.mark.timeout(300)
def test_a_tiny_adapt_protocol_pairs_the_ways_per_model_seed(tmp_path):
    protocol = json.loads((ROOT / "lab/results/inventory/seasonal-adapt-confirmatory/protocol.json").read_text())
    protocol.update(seeds=[0, 1], eval_episodes=3, only=["history"],
                    tiny_models={"episodes": 1, "envs": 8, "episode_length": 30, "window": 15})
    protocol["adapt"]["episodes"] = 1
    r = run_protocol("lab/scripts/seasonal_adapt_confirmatory.py", protocol, tmp_path)
    assert r["targets"] == ["history"] and [s["seed"] for s in r["per_seed"]] == [0, 1]
    for c in r["claims"]:
        assert c["diffs"] == pytest.approx([a - b for a, b in zip(r["pooled"][c["arm"]], r["pooled"][c["reference"]])])
    assert (tmp_path / "runs" / "learned-s1" / "policy.safetensors").is_file()
