"""Paired differences and IQM on hand-checkable numbers (cogol_ros/analysis/stats.py)."""
import numpy as np
import pytest

from cogol_ros.analysis.stats import comparison_summary, iqm, paired_difference


def test_paired_t_interval_by_hand():
    a = [3.0, 5.0, 4.0, 6.0]
    b = [1.0, 2.0, 2.0, 2.0]  # differences 2, 3, 2, 4: mean 2.75, sd 0.9574, se 0.4787
    r = paired_difference(a, b)
    se = np.std([2, 3, 2, 4], ddof=1) / 2
    t = 3.182446305284263  # Student's t, 0.975 quantile, 3 degrees of freedom
    assert r["mean"] == pytest.approx(2.75)
    assert r["ci95"] == pytest.approx([2.75 - t * se, 2.75 + t * se])
    assert r["diffs"] == [2.0, 3.0, 2.0, 4.0] and r["n"] == 4 and r["holds"] == "above"
    lo, hi = r["ci95_bootstrap"]
    assert 2.0 <= lo <= 2.75 <= hi <= 4.0


def test_pairing_is_what_decides():
    """Unpaired the two samples overlap widely; paired, every seed gains 1: the claim holds only paired."""
    base = np.array([-100.0, -20.0, 40.0, 90.0, 10.0])
    r = paired_difference(base + 1.0 + np.array([0.1, -0.1, 0.05, -0.05, 0.0]), base)
    assert r["holds"] == "above" and r["ci95"][0] > 0.8
    mixed = paired_difference([1.0, -1.0, 2.0, -2.0], [0.0, 0.0, 0.0, 0.0])
    assert mixed["holds"] == "no" and mixed["ci95"][0] < 0 < mixed["ci95"][1]
    worse = paired_difference([0.0, 0.0, 0.0], [1.0, 1.1, 0.9])
    assert worse["holds"] == "below"


def test_paired_rejects_bad_input():
    with pytest.raises(ValueError, match="2 seeds"):
        paired_difference([1.0], [2.0])
    with pytest.raises(ValueError, match="equal"):
        paired_difference([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="finite"):
        paired_difference([1.0, np.nan], [1.0, 2.0])


def test_iqm_is_the_interquartile_mean_of_all_runs():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(8, 3))
    flat = np.sort(x.ravel())  # 24 values: the IQM averages the middle 12
    r = iqm({"m": x}, reps=500)["m"]
    assert r["iqm"] == pytest.approx(flat[6:18].mean())
    assert r["ci95"][0] <= r["iqm"] <= r["ci95"][1] and r["seeds"] == 8 and r["tasks"] == 3
    state = np.random.get_state()[1].copy()
    iqm({"m": x}, reps=100)
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # the global generator is left as found


def test_summary_pairs_by_seed_not_by_order():
    runs = [{"algo": "cogol", "seed": s, "per_z": {"1": 10.0 + s, "2": 20.0 + s}} for s in (2, 0, 1)]
    runs += [{"algo": "situational", "seed": s, "per_z": {"1": 9.0 + s, "2": 18.0 + s}} for s in (0, 1, 2)]
    out = comparison_summary(runs, [("cogol", "situational")], ["1", "2"], {"test": ["2"], "train": ["1"]})
    assert out["seeds"] == 3
    assert out["paired"]["cogol-situational"]["1"]["diffs"] == [1.0, 1.0, 1.0]
    assert out["paired"]["cogol-situational"]["2"]["diffs"] == [2.0, 2.0, 2.0]
    assert out["paired_pooled"]["cogol-situational"]["test"]["mean"] == pytest.approx(2.0)
    assert set(out["iqm"]["test"]) == {"cogol", "situational"}
    runs.append({"algo": "situational", "seed": 7, "per_z": {"1": 0.0, "2": 0.0}})
    with pytest.raises(ValueError, match="different seeds"):
        comparison_summary(runs, [("cogol", "situational")], ["1", "2"], {"test": ["2"]})


def test_one_seed_gives_no_intervals():
    runs = [{"algo": a, "seed": 0, "per_z": {"1": 1.0}} for a in ("cogol", "situational")]
    out = comparison_summary(runs, [("cogol", "situational")], ["1"], {"test": ["1"]})
    assert out["seeds"] == 1 and out["paired"] == {} and out["iqm"] == {} and "fewer than 2" in out["note"]


def test_holm_by_hand():
    from cogol_ros.analysis.stats import holm

    # sorted 0.01, 0.02, 0.04, 0.30 -> 4 * 0.01, 3 * 0.02, 2 * 0.04, 1 * 0.30 = 0.04, 0.06, 0.08, 0.30
    assert holm([0.04, 0.01, 0.30, 0.02]) == pytest.approx([0.08, 0.04, 0.30, 0.06])
    # step-down keeps the adjusted values monotone: 3 * 0.01 = 0.03, 2 * 0.011 = 0.022 -> 0.03
    assert holm([0.011, 0.01, 0.5]) == pytest.approx([0.03, 0.03, 0.5])
    assert holm([0.6, 0.9]) == pytest.approx([1.0, 1.0])  # capped at 1
    with pytest.raises(ValueError, match="p-values"):
        holm([0.1, 1.5])


def test_confirmatory_claims_pair_seeds_and_correct_together():
    from cogol_ros.analysis.stats import confirmatory_summary

    gains = {"1": [1.0, 1.2, 0.9, 1.1, 1.0], "2": [0.5, -0.4, 0.3, -0.2, 0.1]}
    runs = [{"algo": "situational", "seed": s, "per_z": {"1": -10.0 - s, "2": -20.0 + s}} for s in range(5)]
    runs += [{"algo": "cogol", "seed": s, "per_z": {z: r["per_z"][z] + gains[z][s] for z in ("1", "2")}}
             for s, r in zip(range(5), runs)]
    result = {"runs": runs, "train_z": [], "test_z": ["1", "2"], "reference": {"zero-action": {"1": -9.0, "2": -30.0}}}
    claims = [{"name": "gain at 1", "a": "cogol", "b": "situational", "where": "1"},
              {"name": "gain at 2", "a": "cogol", "b": "situational", "where": "2"},
              {"name": "above still", "a": "cogol", "b": "zero-action", "where": "test pooled"},
              {"name": "within 10%", "a": "cogol", "b": "situational", "where": "1", "scale": 1.1}]
    out = confirmatory_summary(result, "p1", claims)
    assert out["protocol"] == "p1" and [c["name"] for c in out["claims"]] == [c["name"] for c in claims]
    one, two, still, ratio = out["claims"]
    assert one["comparison"] == "cogol-situational" and one["mean"] == pytest.approx(1.04) and one["holds"]
    assert two["mean"] == pytest.approx(0.06) and not two["holds"]
    # the zero action is one number per z for every seed: cogol's pooled mean minus (-9 - 30) / 2
    cogol_pooled = np.mean([np.mean([r["per_z"]["1"], r["per_z"]["2"]]) for r in runs[5:]])
    assert still["comparison"] == "cogol-zero-action" and still["mean"] == pytest.approx(cogol_pooled + 19.5)
    # a - 1.1 b with b negative (returns): cost within 10% of b's
    assert ratio["comparison"] == "cogol-1.1x-situational"
    assert ratio["mean"] == pytest.approx(np.mean([r["per_z"]["1"] for r in runs[5:]]) -
                                          1.1 * np.mean([r["per_z"]["1"] for r in runs[:5]]))
    ps = [c["p"] for c in out["claims"]]
    from cogol_ros.analysis.stats import holm
    assert [c["p_holm"] for c in out["claims"]] == pytest.approx(holm(ps))
    assert all(c["p_holm"] >= c["p"] for c in out["claims"])
    with pytest.raises(ValueError, match="no z"):
        confirmatory_summary(result, "p1", [{"name": "x", "a": "cogol", "b": "situational", "where": "3"}])
    with pytest.raises(ValueError, match="unique"):
        confirmatory_summary(result, "p1", claims[:1] * 2)


def test_cogol_stats_recomputes_a_confirmatory_result_and_prints_its_claims(tmp_path, capsys):
    """`cogol stats FILE --write` recomputes the summary from the per-seed runs, the claims block included, and prints
    each claim as listed before the run (the committed tracking confirmatory result)."""
    import json
    import shutil
    from pathlib import Path

    from cogol_ros.cli import main

    src = Path(__file__).resolve().parents[1] / "lab" / "results" / "tracking" / "confirmatory" / "tracking.json"
    path = tmp_path / "tracking.json"
    shutil.copy(src, path)
    before = json.loads(path.read_text())["summary"]["confirmatory"]
    assert main(["stats", str(path), "--write"]) == 0
    out = capsys.readouterr().out
    after = json.loads(path.read_text())["summary"]["confirmatory"]
    assert [c["name"] for c in after["claims"]] == [c["name"] for c in before["claims"]]
    for a, b in zip(after["claims"], before["claims"]):
        assert a["holds"] == b["holds"] and abs(a["p_holm"] - b["p_holm"]) < 1e-9
        assert f"{'holds' if a['holds'] else 'not established'}: {a['name']}" in out
    assert "Holm over 6 claims" in out
