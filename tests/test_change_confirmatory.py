"""lab/scripts/change_confirmatory.py on a tiny protocol: the mean paths, the oracle's blocks, the claims' tests."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import run_protocol

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "lab/results/lost-sales-scale/change-confirmatory/protocol.json"


def test_mean_paths_and_oracle_blocks_follow_the_protocol():
    sys.path.insert(0, str(ROOT / "lab" / "scripts"))
    try:
        import change_confirmatory as cc
    finally:
        sys.path.pop(0)
    shift = {"kind": "shift", "before": 10.0, "after": 20.0, "at": 500}
    m = cc.mean_path(shift, 2000)
    assert m[499] == 10.0 and m[500] == 20.0 and m.shape == (2000,)
    assert cc.oracle_blocks(shift, 2000) == [(0, 500, 10.0), (500, 2000, 20.0)]
    trend = {"kind": "trend", "start": 10.0, "end": 20.0}
    m = cc.mean_path(trend, 2000)
    assert m[0] == 10.0 and m[-1] == 20.0 and np.all(np.diff(m) > 0)
    blocks = cc.oracle_blocks(trend, 2000)
    assert len(blocks) == 20 and blocks[0][:2] == (0, 100) and blocks[-1][:2] == (1900, 2000)
    assert all(m[a] <= mean <= m[b - 1] for a, b, mean in blocks)
    with pytest.raises(ValueError, match="shift or trend"):
        cc.mean_path({"kind": "step"}, 10)


@pytest.mark.timeout(300)
def test_a_tiny_protocol_tests_each_claim_against_98_percent_of_the_oracle(tmp_path):
    protocol = json.loads(PROTOCOL.read_text())
    protocol.update(periods=200, trajectories=3)
    protocol["scenarios"]["level-shift"]["mean_path"]["at"] = 80
    r = run_protocol("lab/scripts/change_confirmatory.py", protocol, tmp_path)
    assert [c["name"] for c in r["claims"]] == [c["name"] for c in protocol["claims"]]
    for c in r["claims"]:
        prof = r["scenarios"][c["scenario"]]["profit_per_period"]
        assert c["diffs"] == pytest.approx([a - 0.98 * o for a, o in zip(prof[c["agent"]], prof["oracle"])])
        assert c["p_holm"] >= c["p"] and c["n"] == 3
    tuning = r["scenarios"]["level-shift"]["oracle_tuning"]
    assert [t["mean"] for t in tuning] == [10.0, 20.0] and tuning[1]["level"] > tuning[0]["level"]


def test_the_committed_protocols_pass_the_check_and_a_file_outside_git_does_not(tmp_path):
    from lab.protocols import committed_as_is

    assert committed_as_is(PROTOCOL) and committed_as_is(PROTOCOL.with_name("..") / "adapt-confirmatory" / "protocol.json")
    copy = tmp_path / "protocol.json"
    copy.write_text(PROTOCOL.read_text())
    assert not committed_as_is(copy) and not committed_as_is(tmp_path / "missing.json")
