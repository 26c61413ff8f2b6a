"""One interface for every learner: `cogol train --algo NAME` trains each hindsight learner from its typed config
(resumably), `learners.load` reads back whatever a learner wrote by its kind, and the agent acts, saves and loads
to the same actions; bad settings are one-line errors that list the valid names."""
import json

import numpy as np
import pytest

from cogol_ros import cli, learners
from cogol_ros.envs.inventory import InventoryVec
from cogol_ros.inventory.history_replay import Economics, replay
from cogol_ros.learners import LEARNERS

TINY = {"hindsight": {"episodes": 2, "envs": 8, "episode_length": 40, "window": 20, "belief": False, "save_every": 1},
        "scaled-hindsight": {"episodes": 2, "envs": 8, "episode_length": 40, "window": 20, "save_every": 1},
        "seasonal-hindsight": {"episodes": 2, "envs": 8, "episode_length": 30, "window": 15, "save_every": 1}}


def _orders(agent, env: str) -> np.ndarray:
    """What the agent orders on fixed demand: a lost-sales replay, or an episode of the seasonal warehouse."""
    if env == "lost_sales":
        demand = np.random.default_rng(4).poisson(9.0, (4, 60))
        return replay(agent, demand, Economics(lead_time=2, holding_cost=1.0, penalty=9.0, warmup=0))["ordered"]
    z = np.array([[5.0, 0.0, 7.0, 0.1, 0.05]])
    venv = InventoryVec(num_envs=4, z=np.repeat(z, 4, 0), autoreset=False, lead_time=2, action="order_quantity",
                        max_order=1e9)
    obs, _ = venv.reset(seed=3)
    streams = agent.with_streams(4)
    streams.reset()
    out = []
    for _ in range(venv.episode_length):
        obs, _, _, _, info = venv.step(streams.step(obs["state"], obs["situation"]))
        out.append(info["ordered"])
    return np.array(out)


def _train_args(name: str, out) -> list[str]:
    sets = [x for k, v in TINY[name].items() for x in ("--set", f"{k}={json.dumps(v)}")]
    return ["train", "--algo", name, "--out", str(out), "--quiet", *sets]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", list(LEARNERS))
def test_each_learner_trains_from_the_cli_then_loads_acts_and_saves(name, tmp_path, capsys):
    assert set(TINY) == set(LEARNERS)
    out = tmp_path / "run"
    assert cli.main(_train_args(name, out)) == 0
    path = out / "policy.safetensors"
    assert f"policy file: {path}" in capsys.readouterr().out
    cfg = json.loads((out / "train.json").read_text())["config"]
    assert all(cfg[k] == v for k, v in TINY[name].items()) and len(json.loads((out / "train.json").read_text())[
        "history"]) == 2
    agent = learners.load(path, num_streams=4)
    orders = _orders(agent, LEARNERS[name].env)
    assert orders.shape[0] > 1 and np.all(np.isfinite(orders)) and np.all(orders >= 0) and orders.sum() > 0
    agent.save(tmp_path / "again.safetensors")
    assert np.array_equal(_orders(learners.load(tmp_path / "again.safetensors", num_streams=4), LEARNERS[name].env),
                          orders)
    before = path.stat().st_mtime_ns
    assert cli.main(_train_args(name, out)) == 0  # a finished run of the same config returns at once
    assert path.stat().st_mtime_ns == before


def test_seeds_train_one_folder_each_and_load_a_sac_policy_too(tmp_path, capsys):
    args = _train_args("scaled-hindsight", tmp_path)
    args[args.index("--out") + 1] = str(tmp_path / "runs")
    assert cli.main([*args, "--seeds", "3,4"]) == 0
    for s in (3, 4):
        assert json.loads((tmp_path / "runs" / f"s{s}" / "train.json").read_text())["config"]["seed"] == s
    from cogol_ros.learn.policy import Policy

    assert isinstance(learners.load("cogol_ros/assets/tracking_cogol.safetensors"), Policy)


@pytest.mark.parametrize("args, message", [
    (["--algo", "scaled-hindsight", "--set", "epochs=3"],
     "--set epochs: scaled-hindsight has no such setting (valid: family, estimate, episodes,"),
    (["--algo", "seasonal-hindsight", "--steps", "100"], "--steps is an option of the SAC family's trainer"),
    (["--algo", "seasonal-hindsight", "--env", "lost_sales"], "--env lost_sales: seasonal-hindsight learns on env "
                                                               "inventory"),
    (["--algo", "cogol", "--set", "episodes=3"], "--set configures a hindsight learner"),
    (["--algo", "hindsight", "--set", "episodes"], "--set 'episodes': expected NAME=VALUE"),
    (["--algo", "hindsight", "--set", "episodes=0"], "HindsightConfig.episodes must be >= 1, got 0"),
    (["--algo", "hindsight", "--seeds", "1,2", "--set", "seed=3"], "give the seeds once"),
])
def test_bad_settings_are_one_line_errors_before_any_run(args, message, tmp_path, capsys):
    assert cli.main(["train", *args, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("cogol: error: ") and message in err, err
    assert not (tmp_path / "run").exists()
