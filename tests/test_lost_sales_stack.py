"""The lost-sales env deployed: its own adapter, its period terms, CBS as a rule file, the
hindsight policy as an agent the policy node runs, and one benchmark instance through the stack (`cogol demo`)."""
import json
import os
import random
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cogol_ros.deploy.contract import layout
from cogol_ros.envs import ReplaySource, adapter, make_vec
from cogol_ros.envs import inventory, lost_sales_env
from cogol_ros.inventory.agent_files import checkpoint_kind, is_agent_file, load_agent_file
from cogol_ros.inventory.lost_sales_benchmark import instance, stack_env_kwargs, z_row
from cogol_ros.inventory.lost_sales_policy import LostSalesCBS
from cogol_ros.inventory.lost_sales_rules import simulate_cbs
from cogol_ros.inventory.rules import load_rule, save_rule

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "cogol_ros/assets"
HINDSIGHT = ASSETS / "lost_sales_hindsight.safetensors"
DOMAIN = random.SystemRandom().randint(1, 101)


def test_each_warehouse_env_has_its_own_adapter():
    from cogol_bringup.demo import demos

    assert adapter("inventory") is inventory.ADAPTER
    assert adapter("lost_sales", lead_time=3) is lost_sales_env.ADAPTER
    assert list(demos()) == ["tracking", "inventory", "lost-sales"]  # `cogol demo --skip-lost-sales` as before
    # the sim publishes the orders it placed: the policy node mirrors nothing on action_cmd
    assert layout("lost_sales").policy_topics == ("action",)
    assert layout("tracking").policy_topics == ("action", "action_cmd")
    # a recording's names tell the env apart, each adapter's hook answering only for its own
    spec = lost_sales_env.make_spec(observation="censored")
    names = (spec.state_names, spec.situation_names, ("order",))
    assert lost_sales_env.kwargs_from_names(*names) == {"observation": "censored",
                                                        "max_lead_time": lost_sales_env.MAX_LEAD_TIME}
    assert inventory.kwargs_from_names(*names) is None
    seasonal = inventory.make_spec()
    assert lost_sales_env.kwargs_from_names(seasonal.state_names, seasonal.situation_names, None) is None


def test_the_old_spelling_inventory_model_lost_sales_gives_the_lost_sales_adapter_and_layout(monkeypatch):
    from cogol_ros import envs

    monkeypatch.setattr(envs, "_warned", set())
    with pytest.warns(FutureWarning, match="old spelling"):
        assert adapter("inventory", model="lost_sales", lead_time=3) is lost_sales_env.ADAPTER
    lay = layout("inventory", model="lost_sales")
    assert lay == layout("lost_sales") and lay.env == "lost_sales"


def test_period_terms_conserve_units_and_give_the_literatures_profit_and_cost():
    rng = np.random.default_rng(3)
    for lead in (0, 1, 4):
        env = make_vec("lost_sales", num_envs=3, z=np.array(z_row(instance("p5-L1-poisson"))),
                       autoreset=False, lead_time=lead, lost_sales_penalty=7.0, holding_cost=0.5, episode_length=40)
        env.reset(seed=lead)
        arrived = sold = ordered = 0.0
        for _ in range(40):
            _, reward, _, _, info = env.step(rng.integers(0, 25, size=(3, 1)).astype(float))
            arrived, sold, ordered = arrived + info["arrived"], sold + info["sales"], ordered + info["ordered"]
            assert np.allclose(info["revenue"] - info["ordering_cost"] - info["holding_cost"] - info["lost_sales_cost"],
                               info["profit"])
            assert np.allclose(info["holding_cost"] + info["lost_margin"], info["cost"]) and np.allclose(reward,
                                                                                                      -info["cost"])
            assert np.allclose(info["revenue"], 7.0 * info["sales"]) and np.allclose(info["lost_margin"],
                                                                                     7.0 * info["lost_units"])
        # what reached the shelf, less what was sold, is on hand; the rest of the orders are still in transit
        assert np.allclose(arrived - sold, info["on_hand"])
        in_transit = env.plant.in_transit().sum(-1) + (env.plant.onhand - info["on_hand"])
        assert np.allclose(ordered - arrived, in_transit)


def test_the_cbs_rule_file_acts_as_the_literatures_simulator_scores_it(tmp_path):
    """CBS stepped on the env's messages (one rule, 20 streams, from its rule file) earns per trajectory what
    `simulate_cbs` (the benchmark's vectorised simulator) gives for the same demand matrix and (S, r)."""
    inst = instance("p10-L3-geometric")
    demand = np.random.default_rng(0).geometric(1 / 11, size=(20, 120)) - 1
    path = save_rule(LostSalesCBS({"level": 41, "cap": 9}, {"observation": "censored"}), tmp_path / "cbs.json")
    assert is_agent_file(path)
    assert json.loads(path.read_text())["env"] == "lost_sales"
    rule = load_agent_file(path, num_streams=20)
    assert isinstance(rule, LostSalesCBS) and rule.params == {"level": 41.0, "cap": 9.0}
    assert load_rule(path).meta["env"] == "lost_sales"
    assert load_rule(path).meta["env_kwargs"] == {"observation": "censored"}
    kw = stack_env_kwargs(inst, 120)
    env = make_vec("lost_sales", num_envs=20, z=np.array(z_row(inst)), autoreset=False, **kw)
    obs, _ = env.reset(seed=0, options={"situation_source": ReplaySource(demand[:, :, None])})
    profit = np.zeros(20)
    for _ in range(120):
        obs, _, _, _, info = env.step(rule.step(obs["state"], obs["situation"]))
        profit += info["profit"]
    want = simulate_cbs(demand, inst.lead_time, inst.holding, inst.penalty, [41], [9], horizons=(120,))
    assert np.allclose(profit / 120, want.profit_prefix[120][0])
    with pytest.raises(ValueError, match="model='seasonal' names the inventory env"):
        LostSalesCBS({"level": 1, "cap": 1}, {"model": "seasonal"})
    with pytest.raises(ValueError, match="its env_kwargs are among observation, max_order, max_lead_time"):
        LostSalesCBS({"level": 1, "cap": 1}, {"num_skus": 2})
    with pytest.raises(ValueError, match="level and cap"):
        LostSalesCBS({"level": 1}, {})


def test_a_rule_file_of_before_env_inventory_model_lost_sales_loads_as_the_lost_sales_env(tmp_path, monkeypatch):
    """A rule file of before (env "inventory", env_kwargs model=lost_sales: the shipped CBS file as it was until
    issue 32, written here) loads as the lost_sales env with one FutureWarning, and acts as the shipped file, which
    is in the new spelling and loads without a warning."""
    import warnings

    from cogol_ros import envs

    shipped = json.loads((ASSETS / "lost_sales_cbs.json").read_text())
    assert shipped["env"] == "lost_sales" and shipped["env_kwargs"] == {"observation": "censored"}
    before = tmp_path / "lost_sales_cbs_before.json"
    before.write_text(json.dumps({**shipped, "env": "inventory",
                                  "env_kwargs": {"model": "lost_sales", **shipped["env_kwargs"]}}, indent=1))
    monkeypatch.setattr(envs, "_warned", set())
    with pytest.warns(FutureWarning, match="old spelling of env 'lost_sales'"):
        old = load_rule(before, num_streams=4)
    assert old.meta["env"] == "lost_sales" and old.meta["env_kwargs"] == {"observation": "censored"}
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)
        new = load_rule(ASSETS / "lost_sales_cbs.json", num_streams=4)
    assert new.meta == old.meta
    assert json.loads(save_rule(old, tmp_path / "new.json").read_text()) == shipped
    s = np.zeros((4, len(old.spec.state_names)))
    s[:, 0] = [0, 10, 40, 80]
    c = np.zeros((4, len(old.spec.situation_names)))
    assert np.array_equal(old.step(s, c), new.step(s, c))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**json.loads((ASSETS / "inventory_ewma.json").read_text()), "env": "lost_sales"}))
    with pytest.raises(ValueError, match="acts on the inventory env, but the file says lost_sales"):
        load_rule(bad)


def test_the_online_rule_stepped_on_the_env_orders_as_the_batch_online_rule(tmp_path):
    """The online KM-CBS rule from its rule file, stepped on the env's censored situations, places the orders
    `run_online_cbs` places on the same demand matrix (same estimate, schedule and tuning draws)."""
    from cogol_ros.inventory.lost_sales_policy import LostSalesOnlineCBS
    from cogol_ros.inventory.online_cbs import OnlineCBSConfig, run_online_cbs

    inst = instance("p10-L3-geometric")
    demand = np.random.default_rng(5).geometric(1 / 11, size=(12, 90)) - 1
    params = {"paths": 2, "sim_periods": 60, "sim_warmup": 10, "retune_at": [10, 20, 40, 80]}
    path = save_rule(LostSalesOnlineCBS(params, {}), tmp_path / "online.json")
    rule = load_agent_file(path, num_streams=12)
    assert isinstance(rule, LostSalesOnlineCBS) and rule.cfg.retune_at == (10, 20, 40, 80)
    kw = stack_env_kwargs(inst, 90)
    env = make_vec("lost_sales", num_envs=12, z=np.array(z_row(inst)), autoreset=False, **kw)
    obs, _ = env.reset(seed=0, options={"situation_source": ReplaySource(demand[:, :, None])})
    rule.reset()
    orders = []
    for _ in range(90):
        a = rule.step(obs["state"], obs["situation"])
        orders.append(a[:, 0])
        obs, *_ = env.step(a)
    want = run_online_cbs(demand, inst.lead_time, inst.holding, inst.penalty, (90,), OnlineCBSConfig(
        **{**params, "retune_at": (10, 20, 40, 80)}))
    assert np.array_equal(np.column_stack(orders), want.orders)
    with pytest.raises(ValueError, match="all at once"):
        rule.reset([0])


def test_agent_files_tell_a_hindsight_policy_from_a_policy_checkpoint(tmp_path):
    assert checkpoint_kind(HINDSIGHT) == "hindsight-policy" and is_agent_file(HINDSIGHT)
    assert checkpoint_kind(ASSETS / "tracking_cogol.safetensors") == "policy"
    assert not is_agent_file(ASSETS / "tracking_cogol.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    assert checkpoint_kind(tmp_path / "junk.safetensors") is None and not is_agent_file(tmp_path / "junk.safetensors")
    with pytest.raises(ValueError, match="'policy'"):
        load_agent_file(ASSETS / "tracking_cogol.safetensors")
    policy = load_agent_file(HINDSIGHT)
    assert policy.meta["env"] == "lost_sales" and "model" not in policy.meta["env_kwargs"]
    assert policy.input.part_names == ("state", "situation")  # its belief streams inside it: no belief topic


def test_the_hindsight_policy_steps_one_streams_vectors_as_a_batch_does():
    inst = instance("p5-L5-geometric")
    kw = stack_env_kwargs(inst, 60)
    env = make_vec("lost_sales", num_envs=3, z=np.array(z_row(inst)), autoreset=False, **kw)
    obs, _ = env.reset(seed=1)
    batch, solo = load_agent_file(HINDSIGHT, num_streams=3), [load_agent_file(HINDSIGHT) for _ in range(3)]
    for _ in range(60):
        a = batch.step(obs["state"], obs["situation"])
        for i, p in enumerate(solo):
            assert np.array_equal(p.step(obs["state"][i], obs["situation"][i]), a[i:i + 1])
        obs, *_ = env.step(a)
    with pytest.raises(ValueError, match="state must be finite"):
        solo[0].step(np.full(obs["state"].shape[1], np.nan), obs["situation"][0])


def test_a_launch_of_the_hindsight_policy_runs_it_in_the_policy_node_without_a_belief_node():
    from cogol_bringup.stack import launch_config, processes

    inst = instance("p10-L3-geometric")
    cfg = launch_config({"agent": str(HINDSIGHT), "env_kwargs": json.dumps(stack_env_kwargs(inst, 50)),
                         "z": ",".join(map(str, z_row(inst))), "record": ""})
    assert cfg.is_rule and not cfg.uses_belief
    nodes = {p.name: p for p in processes(cfg)}
    assert "belief_node" not in nodes and nodes["policy_node"].parameters["agent"] == str(HINDSIGHT)
    assert "kpi_node" in nodes  # the lost-sales adapter's monitor


@pytest.mark.timeout(300)
def test_the_lost_sales_demo_runs_an_instance_through_the_stack_as_offline(tmp_path):
    """`cogol demo` lost-sales part: the hindsight policy, the online rule and CBS as policy nodes on the instance (censored sales,
    kpi node, recorder, report); each printed row is its report's, each agent's profit per period equals the agent
    stepped offline on the same seed, no step took a safe action, and the live KPIs end on the report's."""
    out = tmp_path / "demo"
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN)}
    proc = subprocess.run([str(ROOT / ".venv/bin/cogol"), "demo", "--skip-tracking", "--skip-inventory", "--out",
                           str(out)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    text = proc.stdout
    sel = json.loads((ASSETS / "lost_sales_selection.json").read_text())
    inst = instance(sel["instance"])
    kw = stack_env_kwargs(inst, sel["periods"])
    for name, agent in (("hindsight", HINDSIGHT), ("online-rule", ASSETS / "lost_sales_online.json"),
                        ("cbs-true", ASSETS / "lost_sales_cbs.json")):
        (path,) = sorted(out.glob(f"report_lost_sales_{name}_*/report.json"))
        rep = json.loads(path.read_text())
        (ep,) = rep["episodes"]
        assert rep["env"] == "lost_sales" and "model" not in rep["env_kwargs"] and ep["steps"] == sel["periods"] and ep["safe_actions"] == 0
        k = ep["kpis"]
        row = (f"{name:>12}  {k['profit_per_period']:13.2f}  {k['cost_per_period']:11.2f}  {k['fill_rate']:9.3f}  "
               f"{k['cycle_service_level']:12.3f}")
        assert row in text, (row, text)
        assert k["cost_per_period"] * ep["steps"] == pytest.approx(-ep["return"], abs=1e-6)
        policy = load_agent_file(agent)
        sim = make_vec("lost_sales", num_envs=1, z=np.array(z_row(inst)), autoreset=False, **kw)
        obs, _ = sim.reset(seed=0)
        policy.reset()
        profit = 0.0
        for _ in range(sel["periods"]):
            obs, _, _, _, info = sim.step(policy.step(obs["state"], obs["situation"]))
            profit += float(info["profit"][0])
        assert k["profit_per_period"] == pytest.approx(profit / sel["periods"], abs=1e-9)
        assert f"live on the kpi topic (kpi_node), period {sel['periods']}: profit/period {profit / sel['periods']:.2f}" \
            in text
    assert f"hindsight {sel['cold_start_profit']['hindsight']:.2f}" in text  # the protocol's figure beside the path


def test_cogol_up_sets_the_instance_with_env_args_on_top_of_the_agents_kwargs():
    from cogol_bringup.commands import stack_config
    from cogol_ros.cli import build_parser

    a = build_parser().parse_args(["up", str(HINDSIGHT), "--env-arg", "lead_time=3", "--env-arg",
                                   "lost_sales_penalty=10", "--z", ",".join(map(str, z_row(instance("p10-L3-poisson"))))])
    cfg = stack_config(a, a.agent)
    assert cfg.env == "lost_sales"
    assert cfg.env_kwargs == {"observation": "censored", "max_order": 60, "max_lead_time": 10,
                              "lead_time": 3, "lost_sales_penalty": 10}
    assert cfg.is_rule and cfg.sim_config().env_kwargs["lead_time"] == 3
