"""A CI-sized run of `cogol reproduce tracking`: the same code path, tiny budgets."""
import json

import pytest

from cogol_ros.reproduce import TrackingExperiment, run_tracking


@pytest.mark.timeout(300)
def test_tracking_experiment_writes_json_and_plot(tmp_path):
    exp = TrackingExperiment(seeds=(0, 1), algos=("situational", "cogol"), steps=400, eval_episodes=2, workers=1,
                             train_overrides={"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5,
                                              "vae_updates_per_episode": 1, "num_offline_per_z": 2,
                                              "sac": {"batch_size": 16}},
                             hidden=(16, 16))
    result = run_tracking(tmp_path, exp)
    saved = json.loads((tmp_path / "tracking.json").read_text())
    assert (tmp_path / "tracking.png").stat().st_size > 1000
    assert saved["test_z"] == ["1.5", "3", "3.5"] and set(saved["table"]) == {"situational", "cogol"}
    for algo in ("situational", "cogol"):
        row = saved["table"][algo]["per_z"]["3.5"]
        assert len(row["seeds"]) == 2 and row["ci95"][0] <= row["mean"] <= row["ci95"][1]
    assert set(result["gain_extrapolation"]) == {"3", "3.5"}
    ref = saved["reference"]
    assert all(ref["pd-told-z"][z] > ref["pd-only-c"][z] for z in saved["test_z"])
    again = run_tracking(tmp_path, exp)  # an interrupted experiment re-run trains only what is missing
    assert [r["train_seconds"] for r in again["runs"]] == [None] * 4
    assert [r["per_z"] for r in again["runs"]] == [r["per_z"] for r in result["runs"]]


def test_belief_figure(tmp_path):
    from cogol_ros.reproduce import run_belief

    result = run_belief(tmp_path, length=60)
    assert (tmp_path / "belief.png").stat().st_size > 1000
    mean = __import__("numpy").asarray(result["belief_mean"])
    assert mean.shape == (4, 60, 2)
    assert set(result["step_rmse"]) == {"0.5", "1.5", "2.5", "3.5"}
    # the shipped checkpoint's decoder recovers the target speed of training-range z (0.15 rad/s covers
    # the sample noise of 60 steps, ~0.03 rad/s, and the belief's error)
    for z in ("0.5", "1.5", "2.5"):
        assert abs(result["mean_reconstructed_speed"][z] - float(z)) < 0.15
