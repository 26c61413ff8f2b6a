"""lab/scripts/scale_confirmatory.py on a tiny protocol: the problems in the protocol's order, the references and the
agents on the same demand, each claim's pairing recomputed from the stored per-trajectory profits."""
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import refuses_an_uncommitted_copy, run_protocol

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = ROOT / "lab/results/lost-sales-scale/scale-confirmatory/protocol.json"


def _read_profits(path) -> dict:
    import gzip

    with gzip.open(path, "rt") as f:
        return json.loads(f.read())


@pytest.mark.timeout(300)
def test_a_tiny_protocol_pairs_each_claim_per_trajectory(tmp_path):
    protocol = json.loads(PROTOCOL.read_text())
    protocol.update(trajectories=3, periods=300, horizons=[100, 300])
    protocol["problems"].update(means=[0.5, 50.0], lead_times=[0, 12])
    r = run_protocol("lab/scripts/scale_confirmatory.py", protocol, tmp_path)
    keys = [f"{f}-m{m:g}-L{L}" for f in ("poisson", "negative_binomial") for m in (0.5, 50.0) for L in (0, 12)]
    problems = _read_profits(tmp_path / r["profits"])  # the per-trajectory profits, gzip-compressed beside it
    assert list(problems) == keys and list(r["cbs_true"]) == keys
    assert all(r["cbs_true"][k] == problems[k]["cbs_true"] for k in keys)
    for key, prob in problems.items():
        prof = prob["profit_per_period"]
        assert ("online-km-cbs" in prof) == key.endswith("-L0")  # the KM rule holds a pipeline of <= 10 periods
        assert {"cbs-true", "learned", "rule"} <= set(prof)
        assert all(len(v["300"]) == 3 and np.isfinite(v["100"]).all() for v in prof.values())
    # 8 problems x 2 agents within 1% of CBS-true, and the 4 with L <= 10 x 2 agents against the KM rule
    assert r["of"] == len(r["claims"]) == 16 + 8 and r["holding"] == sum(c["holds"] for c in r["claims"])
    for c in r["claims"]:
        prof = problems[c["problem"]]["profit_per_period"]
        if "KM" in c["kind"]:
            d = np.subtract(prof[c["agent"]]["100"], prof["online-km-cbs"]["100"])
        else:
            d = np.subtract(prof[c["agent"]]["300"], 0.99 * np.asarray(prof["cbs-true"]["300"]))
        assert c["mean"] == pytest.approx(d.mean()) and c["n"] == 3 and c["p_holm"] >= c["p"]
    rel = r["relative_to_cbs_true"]["300"]["poisson-m50-L0"]
    assert rel["cbs-true"] == 1.0 and 0.5 < rel["rule"] < 1.1
    assert not (tmp_path / "r.partial.json").exists()  # the finished run leaves no partial file


def test_an_interrupted_run_goes_on_from_its_finished_problems(tmp_path):
    import subprocess
    import sys

    protocol = json.loads(PROTOCOL.read_text())
    protocol.update(trajectories=2, periods=120, horizons=[60, 120])
    protocol["problems"].update(families={"poisson": None}, means=[5.0], lead_times=[0, 3])
    path = tmp_path / "p.json"
    path.write_text(json.dumps(protocol))
    kept = {"poisson-m5-L0": {"cbs_true": {"level": 7, "cap": 9}, "profit_per_period": {
        name: {"60": [1.0, 2.0], "120": [1.5, 2.5]} for name in ("cbs-true", "online-km-cbs", "learned", "rule")}}}
    (tmp_path / "r.partial.json").write_text(json.dumps(kept))
    proc = subprocess.run([sys.executable, "lab/scripts/scale_confirmatory.py", "--protocol", str(path), "--out",
                           str(tmp_path / "r.json")], cwd=ROOT, capture_output=True, text=True, timeout=200)
    assert proc.returncode == 0, proc.stderr[-2000:]
    problems = _read_profits(tmp_path / json.loads((tmp_path / "r.json").read_text())["profits"])
    assert problems["poisson-m5-L0"] == kept["poisson-m5-L0"]  # kept as it was, not run again
    assert problems["poisson-m5-L3"]["cbs_true"]["level"] > 0


def test_the_script_refuses_an_uncommitted_protocol(tmp_path):
    assert "commit the protocol" in refuses_an_uncommitted_copy("lab/scripts/scale_confirmatory.py", PROTOCOL, tmp_path)
