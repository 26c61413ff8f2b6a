"""Files and calls written before lost sales was its own env name it env "inventory" with env_kwargs
{"model": "lost_sales"}: every loader reads that spelling as the lost_sales env, through `cogol_ros.envs.resolve_env`,
with one FutureWarning; the new spelling loads as it is, without one. (Rule files and the CLI:
tests/test_lost_sales_stack.py, tests/test_company_history.py, tests/test_history.py.)"""
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from cogol_ros import envs
from cogol_ros.envs.lost_sales_env import make_spec

OLD = {"env": "inventory", "env_kwargs": {"model": "lost_sales", "observation": "censored", "lead_time": 3}}
NEW = {"env": "lost_sales", "env_kwargs": {"observation": "censored", "lead_time": 3}}


@pytest.fixture
def fresh_warning(monkeypatch):
    """The warning is once per process: each test starts as a process that has not warned yet."""
    monkeypatch.setattr(envs, "_warned", set())


def old_spelling():
    return pytest.warns(FutureWarning, match="env 'inventory' with env_kwargs model='lost_sales' is the old spelling")


def policy_meta(spelling: dict) -> dict:
    spec = make_spec(observation="censored")
    return {**spelling, "algo": "situational", "state_names": list(spec.state_names),
            "situation_names": list(spec.situation_names), "action_names": ["order"], "action_low": [0.0],
            "action_high": [60.0], "config": {}}


@pytest.mark.parametrize("spelling, warns", [(OLD, True), (NEW, False)])
def test_a_checkpoint_header_reads_as_the_lost_sales_env(tmp_path, fresh_warning, spelling, warns):
    """`checkpoint.load` (every checkpoint kind: policy, resume, belief) and `backends.read_meta` (what `cogol up` and
    the launch file read without loading networks)."""
    from cogol_ros.learn import checkpoint
    from cogol_ros.learn.backends import read_meta

    path = tmp_path / "policy.safetensors"
    checkpoint.save(path, {"w": torch.zeros(2)}, policy_meta(spelling), kind="policy")
    if warns:
        with old_spelling():
            meta = read_meta(path)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", FutureWarning)
            meta = read_meta(path)
    assert (meta["env"], meta["env_kwargs"]) == (NEW["env"], NEW["env_kwargs"])
    _, loaded = checkpoint.load(path, kind="policy")
    assert (loaded["env"], loaded["env_kwargs"]) == (NEW["env"], NEW["env_kwargs"])
    assert loaded["state_names"] == meta["state_names"] == policy_meta(NEW)["state_names"]


def test_an_export_of_before_reads_as_the_lost_sales_env_and_so_does_its_layout(fresh_warning):
    from cogol_ros.deploy.contract import Layout, layout
    from cogol_ros.learn.onnx_policy import FORMAT, FORMAT_VERSION, _graph

    old_layout = {**layout("lost_sales", observation="censored").to_dict(), "env": "inventory"}
    props = {"cogol.format": FORMAT, "cogol.format_version": str(FORMAT_VERSION), "cogol.graph": "actor",
             "cogol.meta": json.dumps(policy_meta(OLD)), "cogol.io": "{}", "cogol.normalizer": "{}",
             "cogol.source_sha256": "0" * 64, "cogol.layout": json.dumps(old_layout)}
    with old_spelling():
        g = _graph(props, "actor.onnx")
    assert (g.meta["env"], g.meta["env_kwargs"]) == (NEW["env"], NEW["env_kwargs"])
    assert Layout.from_dict(g.layout) == layout("lost_sales", observation="censored")


@pytest.mark.parametrize("spelling, warns", [(OLD, True), (NEW, False)])
def test_a_bags_begin_event_names_the_lost_sales_env(fresh_warning, spelling, warns):
    """`cogol report`'s `detect_env` on the begin event a sim wrote (env, env_kwargs) and the topic names."""
    from cogol_ros.deploy.report import Episode, _Msg, detect_env

    spec = make_spec(observation="censored")
    ep = Episode("e0", 0, begin={"event": "begin", "episode": "e0", **spelling})
    zero = np.zeros(0)
    ep.topics["state"][1] = _Msg(0, 1, tuple(spec.state_names), np.zeros(spec.state_dim), zero, zero)
    ep.topics["situation"][1] = _Msg(0, 1, tuple(spec.situation_names), np.zeros(spec.situation_dim), zero, zero)
    if warns:
        with old_spelling():
            env, kwargs = detect_env([ep])
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error", FutureWarning)
            env, kwargs = detect_env([ep])
    assert env == "lost_sales"
    assert kwargs == {**NEW["env_kwargs"], "max_lead_time": 10}  # and what the names add


def test_a_bag_whose_event_names_an_unknown_model_is_one_report_error():
    from cogol_ros.deploy.report import Episode, ReportError, detect_env

    ep = Episode("e0", 0, begin={"event": "begin", "episode": "e0", "env": "inventory",
                                 "env_kwargs": {"model": "poisson"}})
    with pytest.raises(ReportError, match="model='poisson' is not an env; the envs are tracking, cheetah-goal"):
        detect_env([ep])


@pytest.mark.parametrize("spelling, warns", [(OLD, True), (NEW, False)])
def test_the_nodes_env_parameters_read_as_the_lost_sales_env(fresh_warning, spelling, warns):
    """The sim's, the feed's and the KPI node's parameters (`-p env:=inventory -p env_kwargs:='{"model": ...}'`)."""
    from sim_node.feed import FeedConfig
    from sim_node.kpi_node import KPINodeConfig
    from sim_node.loop import SimConfig

    params = {"env": spelling["env"], "env_kwargs": json.dumps(spelling["env_kwargs"])}
    ctx = old_spelling() if warns else warnings.catch_warnings()
    with ctx:
        if not warns:
            warnings.simplefilter("error", FutureWarning)
        sim = SimConfig.from_params(params)
        feed = FeedConfig.from_params({**params, "source": "process"})
        kpi = KPINodeConfig.from_params(params)
    for cfg in (sim, feed, kpi):
        assert (cfg.env, cfg.env_kwargs) == (NEW["env"], NEW["env_kwargs"])
    assert kpi.num_skus == 1
    with pytest.raises(ValueError, match="env must be one of inventory, lost_sales"):
        KPINodeConfig.from_params({"env": "tracking"})
    with pytest.raises(ValueError, match="lost_sales: unknown env kwarg"):
        SimConfig.from_params({"env": "lost_sales", "env_kwargs": '{"num_skus": 2}'})


def test_the_stack_and_training_configs_read_the_old_spelling(fresh_warning):
    """`StackConfig` (cogol up, the launch file, the demo) and `TrainConfig` (cogol train, a resume file's config)."""
    from cogol_bringup.stack import StackConfig
    from cogol_ros.learn.trainer import TrainConfig

    agent = "cogol_ros/assets/lost_sales_hindsight.safetensors"
    with old_spelling():
        stack = StackConfig(agent=agent, env="inventory", env_kwargs={"model": "lost_sales", "lead_time": 3})
    assert (stack.env, stack.env_kwargs) == ("lost_sales", {"lead_time": 3})
    assert stack.sim_config().env == "lost_sales" and stack.agent_meta["env"] == "lost_sales"
    train = TrainConfig(env="inventory", algo="situational", env_kwargs={"model": "lost_sales"})
    assert (train.env, train.env_kwargs) == ("lost_sales", {})


def test_a_situation_file_of_before_that_names_inventory_over_lost_sales_channels_reads_as_lost_sales(
        tmp_path, fresh_warning):
    """A situation .npz keeps the env's name, not its kwargs: `from-history --env-arg model=lost_sales` wrote
    "inventory" over the lost-sales channels, and `cogol train --offline-situations` of lost_sales reads it."""
    from cogol_ros import data

    names = make_spec(observation="censored").situation_names
    seqs = np.zeros((2, 5, len(names)))
    seqs[:, :, names.index("cycle_length")] = 1.0
    data.save(data.SituationData(seqs, names, None, "inventory"), tmp_path / "old.npz")
    with old_spelling():
        got = data.load(tmp_path / "old.npz", env="lost_sales")
    assert got.env == "lost_sales" and got.channel_names == names
    seasonal = data.generate("inventory", "test", 1, 5, seed=0)
    data.save(seasonal, tmp_path / "seasonal.npz")
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        assert data.load(tmp_path / "seasonal.npz", env="inventory").env == "inventory"  # the warehouse's own


def test_cogol_eval_with_the_old_env_name_evaluates_a_lost_sales_file_as_its_own_env(capsys):
    """`cogol eval FILE --env inventory` on a lost-sales file (before: its env "inventory", model=lost_sales) prints
    the table `--env lost_sales` prints."""
    from cogol_ros import cli

    rule = "cogol_ros/assets/lost_sales_cbs.json"
    tables = []
    for env in ("inventory", "lost_sales"):
        assert cli.main(["eval", rule, "--env", env, "--episodes", "2"]) == 0
        tables.append(capsys.readouterr().out)
    assert tables[0] == tables[1] and "pooled" in tables[0]


def test_the_launch_files_env_argument_of_before_names_the_lost_sales_env(fresh_warning):
    """`ros2 launch ... agent:=<a lost-sales file> env:=inventory` ran the lost-sales sim before: it still does."""
    from cogol_bringup.stack import launch_config

    agent = "cogol_ros/assets/lost_sales_hindsight.safetensors"
    with old_spelling():
        old = launch_config({"agent": agent, "env": "inventory", "record": ""})
    new = launch_config({"agent": agent, "env": "lost_sales", "record": ""})
    assert old.env == new.env == "lost_sales" and old.env_kwargs == new.env_kwargs
    assert old.sim_config() == new.sim_config()
    with pytest.raises(ValueError, match="env mismatch"):  # a file of another env stays refused
        launch_config({"agent": "cogol_ros/assets/tracking_cogol.safetensors", "env": "inventory", "record": ""})


@pytest.mark.parametrize("name", ["lost_sales_cbs.json", "lost_sales_online.json", "lost_sales_estimated.json"])
def test_the_shipped_lost_sales_rule_files_are_in_the_new_spelling(fresh_warning, name):
    """Issue 32: a `cogol demo`, `cogol backtest` or fleet run of a shipped rule file prints no FutureWarning."""
    from cogol_ros.inventory.rules import load_rule

    path = Path(__file__).resolve().parents[1] / "cogol_ros/assets" / name
    doc = json.loads(path.read_text())
    assert doc["env"] == "lost_sales" and "model" not in doc["env_kwargs"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        rule = load_rule(path)
    assert rule.meta["env"] == "lost_sales"
