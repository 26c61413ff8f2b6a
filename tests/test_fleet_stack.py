"""A company's series through one stack (issue 34): the fleet sim and the fleet agent as real rclpy nodes over DDS,
checked through their topics against the offline `fleet_replay` of the same company (bit for bit, with series
joining and leaving), bad data in one series held without touching the others, and `cogol up --fleet` recording a
bag that `cogol report` reads."""
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cogol_ros.deploy.fleet_contract import (ACTION_CHANNELS, DEMAND_CHANNELS, KPI_CHANNELS, OUTCOME_CHANNELS,
                                             SeriesSet, kpi_table, pack_batch, read_batch)

ROOT = Path(__file__).resolve().parents[1]
ASSETS = ROOT / "cogol_ros/assets"
LEARNED, RULE = str(ASSETS / "lost_sales_scaled.safetensors"), str(ASSETS / "lost_sales_estimated.json")
DOMAIN = random.SystemRandom().randint(1, 101)
DAYS = 60


@pytest.fixture(scope="module")
def company():
    """2 warehouses x 3 SKUs x 60 days; one series joins late and one leaves early."""
    from cogol_ros.data.company import generate_company

    c = generate_company(2, 3, DAYS, seed=1, joins=1, leaves=1)
    first, last = c.first_day, c.last_day
    assert (first > 0).sum() == 1 and (last < DAYS - 1).sum() == 1  # the fixture does what it says
    return c


class Listener:
    """A plain node that hears what a user's dashboard would: series sets, outcomes, KPIs, orders; with a `demand`
    (D, N) it is the feed, publishing each day's demand once it hears that day's state (`corrupt`: {(day, slot): v})."""

    def __init__(self, ctx, demand=None, corrupt=None):
        import rclpy
        from std_msgs.msg import Float64MultiArray, String

        from msgs_doc.ros import qos

        self.node = rclpy.create_node("fleet_listener", context=ctx)
        self.series, self.outcome, self.kpi, self.kpi_day, self.action = [], {}, None, -1, {}
        self.node.create_subscription(String, "fleet_series", lambda m: self.series.append(SeriesSet.from_json(m.data)),
                                      qos("fleet_series"))
        self.node.create_subscription(Float64MultiArray, "fleet_outcome", self._on_outcome, qos("fleet_outcome"), raw=True)
        self.node.create_subscription(Float64MultiArray, "fleet_kpi", self._on_kpi, qos("fleet_kpi"), raw=True)
        self.node.create_subscription(Float64MultiArray, "fleet_action", self._on_action, qos("fleet_action"), raw=True)
        from diagnostic_msgs.msg import DiagnosticArray

        self.status = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: self.status.update(
            {st.hardware_id: {kv.key: kv.value for kv in st.values} for st in m.status}), qos("/diagnostics"))
        self.demand, self.corrupt = demand, corrupt or {}
        if demand is not None:
            self.feed = self.node.create_publisher(Float64MultiArray, "fleet_demand", qos("fleet_demand"))
            self.node.create_subscription(Float64MultiArray, "fleet_state", self._on_state, qos("fleet_state"), raw=True)

    def _on_outcome(self, data):
        b = read_batch(data, "fleet_outcome", OUTCOME_CHANNELS)
        self.outcome[b.day] = b.values.copy()

    def _on_kpi(self, data):
        b = read_batch(data, "fleet_kpi", KPI_CHANNELS)
        self.kpi, self.kpi_day = b.values.copy(), b.day

    def _on_action(self, data):
        b = read_batch(data, "fleet_action", ACTION_CHANNELS)
        self.action[b.day] = b.values.copy()

    def _on_state(self, data):
        b = read_batch(data, "fleet_state")
        d = self.demand[b.day].astype(float)
        for (day, slot), v in self.corrupt.items():
            if day == b.day:
                d[slot] = v
        self.feed.publish(pack_batch(b.version, b.day, DEMAND_CHANNELS, d[:, None]))

    def run(self, name: str) -> np.ndarray:
        """(D, N) of one outcome channel, as heard."""
        k = OUTCOME_CHANNELS.index(name)
        return np.stack([self.outcome[d][:, k] for d in sorted(self.outcome)])


def _stack(ros, company, agent, listener_kw=None, feed_node=False, **sim):
    from rclpy.parameter import Parameter

    from policy_node.fleet_agent import FleetAgentNode
    from sim_node.fleet_feed import FleetFeedNode
    from sim_node.fleet_sim import FleetSimNode

    ctx, ex, add = ros
    listen = Listener(ctx, **(listener_kw or {}))
    add(listen.node)
    if feed_node:
        add(FleetFeedNode(company=company, context=ctx, parameter_overrides=[Parameter("fleet", value="given")]))
    add(FleetAgentNode(context=ctx, parameter_overrides=[Parameter("agent", value=agent),
                                                         Parameter("wait_for", value="fleet_action:2")]))
    params = [Parameter("fleet", value="given"), Parameter("wait_for", value="fleet_outcome:1,fleet_kpi:1")]
    params += [Parameter(k, value=v) for k, v in sim.items()]
    s = add(FleetSimNode(company=company, context=ctx, parameter_overrides=params))
    from helpers import spin_until

    assert spin_until(ex, lambda: s.finished.done() and len(listen.outcome) == DAYS and listen.kpi_day == DAYS - 1,
                      120.0, 0.05), \
        f"{s.loop.day} days stepped, {len(listen.outcome)} outcomes heard"
    return s, listen


@pytest.mark.timeout(240)
@pytest.mark.parametrize("agent", [LEARNED, RULE], ids=["learned", "rule"])
def test_a_fleet_through_the_stack_equals_its_offline_replay_bit_for_bit(ros, company, agent):
    """Every series' orders, sales, lost units, stock and profit heard on fleet_outcome are fleet_replay's, on every
    active day, with one series joining on a later day and one leaving (a new series-set version each), and the
    KPIs on fleet_kpi are fleet_kpis' per series, per warehouse and in total."""
    from cogol_ros.inventory.fleet import fleet_kpis, fleet_replay

    sim, heard = _stack(ros, company, agent)
    offline = fleet_replay(agent, company, sim.loop.econ, cycle=sim.loop.cycle)
    act = company.active
    for ours, theirs in (("ordered", "ordered"), ("sales", "sales"), ("lost_units", "lost"), ("on_hand", "onhand"),
                         ("profit", "profit"), ("demand", "demand")):
        got, want = heard.run(ours), np.asarray(offline[theirs]).T.astype(np.float64)
        assert np.array_equal(got[act], want[act]), ours
        assert not got[~act].any()  # a series not (or no longer) in the set is not played
    assert heard.run("ordered")[act].sum() > 0 and not heard.run("held").any()
    versions = [s.version for s in heard.series]
    assert versions == sorted(set(versions)) and len(versions) == 3  # the start, the join, the leave
    assert [len(s.joined) for s in heard.series] == [5, 1, 0] and [len(s.left) for s in heard.series] == [0, 0, 1]
    live = kpi_table(heard.kpi, company.keys, company.warehouses)
    want = fleet_kpis(offline, company, sim.loop.econ)
    from helpers import spin_until

    _, ex, _ = ros  # the totals and each warehouse's on /diagnostics too (1 Hz: the next status has the last day)
    assert spin_until(ex, lambda: heard.status.get("fleet_sim", {}).get("day") == str(DAYS - 1), 5.0)
    diag = heard.status["fleet_sim"]
    assert float(diag["total.profit"]) == pytest.approx(want["total"]["profit"], abs=1e-3)
    for w in company.warehouses:
        assert float(diag[f"{w}.fill_rate"]) == pytest.approx(want["warehouses"][w]["fill_rate"], abs=1e-4)
    for k in ("profit", "profit_per_day", "fill_rate", "lost_units", "stock_value"):
        assert live["total"][k] == pytest.approx(want["total"][k], rel=1e-12, abs=1e-9), k
        for w in company.warehouses:
            assert live["warehouses"][w][k] == pytest.approx(want["warehouses"][w][k], rel=1e-12, abs=1e-9), (w, k)
        for key in company.keys:
            assert live["series"][key][k] == pytest.approx(want["series"][key][k], rel=1e-12, abs=1e-9), (key, k)


@pytest.mark.timeout(240)
def test_the_fleet_feed_node_replays_the_history_the_sim_would_have_read(ros, company):
    """With demand_source:=feed and the fleet feed node replaying the company, the run is the offline replay's."""
    from cogol_ros.inventory.fleet import fleet_replay

    sim, heard = _stack(ros, company, LEARNED, feed_node=True, demand_source="feed")
    offline = fleet_replay(LEARNED, company, sim.loop.econ, cycle=sim.loop.cycle)
    act = company.active
    for ours, theirs in (("ordered", "ordered"), ("sales", "sales"), ("profit", "profit")):
        assert np.array_equal(heard.run(ours)[act], np.asarray(offline[theirs]).T.astype(float)[act]), ours
    assert sim._diag.counters.get("msgs_fleet_demand") == DAYS and not heard.run("held").any()


@pytest.mark.timeout(240)
def test_bad_feed_values_hold_their_series_only(ros, company):
    """A non-finite demand for one series and a negative one for another, in the feed's messages: those two series
    are held for that day (safe order, counted, logged), and every other series is exactly its offline replay."""
    from cogol_ros.inventory.fleet import fleet_demand, fleet_replay

    demand = fleet_demand(company)[0].T
    bad = {(10, 0): float("nan"), (20, 4): -3.0}
    sim, heard = _stack(ros, company, LEARNED, {"demand": demand, "corrupt": bad}, demand_source="feed")
    held = heard.run("held")
    assert sorted(zip(*np.nonzero(held))) == sorted(bad)
    assert heard.run("ordered")[10, 0] == 0 and heard.run("demand")[20, 4] == 0
    assert sim._diag.counters["rejected_fleet_demand_rows"] == 2 and sim._diag.counters["held_slot_days"] == 2
    offline = fleet_replay(LEARNED, company, sim.loop.econ, cycle=sim.loop.cycle)
    others = [j for j in range(company.num_series) if j not in (0, 4)]
    act = company.active[:, others]
    for ours, theirs in (("ordered", "ordered"), ("sales", "sales"), ("on_hand", "onhand"), ("profit", "profit")):
        got, want = heard.run(ours)[:, others], np.asarray(offline[theirs]).T[:, others].astype(float)
        assert np.array_equal(got[act], want[act]), ours
    before = company.active[:10, 0]  # the held series itself is its replay until the bad day
    assert np.array_equal(heard.run("sales")[:10, 0][before], np.asarray(offline["sales"])[0, :10][before])


@pytest.mark.timeout(120)
def test_the_agent_holds_a_bad_row_on_the_safe_order_and_answers_the_rest(ros):
    """A fleet_state batch with a NaN in one series' row and a negative stock in another's: the agent answers the
    batch, those two rows with the safe order and the safe flag, every order finite; a batch of a version not
    announced yet waits for its series set."""
    import rclpy
    from rclpy.parameter import Parameter
    from std_msgs.msg import Float64MultiArray, String

    from helpers import spin_until
    from msgs_doc.ros import qos
    from policy_node.fleet_agent import FleetAgentNode
    from sim_node.fleet_loop import state_channels

    ctx, ex, add = ros
    agent = add(FleetAgentNode(context=ctx, parameter_overrides=[Parameter("agent", value=LEARNED)]))
    node = add(rclpy.create_node("fleet_user", context=ctx))
    heard = []
    node.create_subscription(Float64MultiArray, "fleet_action", lambda d: heard.append(read_batch(d, "fleet_action")),
                             qos("fleet_action"), raw=True)
    series_pub = node.create_publisher(String, "fleet_series", qos("fleet_series"))
    state_pub = node.create_publisher(Float64MultiArray, "fleet_state", qos("fleet_state"))
    st, si = state_channels(30)
    n = 4
    assert spin_until(ex, lambda: state_pub.get_subscription_count() and agent.count_publishers("fleet_action"), 10.0)
    assert spin_until(ex, lambda: node.count_subscribers("fleet_action") >= 1, 5.0)
    values = np.zeros((n, len(st) + len(si)))
    values[:, len(st) - 3:len(st)] = (2, 0.6, 0.05)
    values[:, len(st):] = (0, 1, 1, 0)
    values[1, 0], values[2, 3] = np.nan, -5.0
    state_pub.publish(pack_batch(1, 0, st + si, values))  # before its series set: held until it comes
    assert not spin_until(ex, lambda: heard, 0.5)
    series_pub.publish(String(data=SeriesSet(1, 0, tuple(f"W/S{j}" for j in range(n)), tuple(range(n)), ("W",), st, si,
                                             tuple(range(n))).to_json()))
    assert spin_until(ex, lambda: heard, 10.0)
    b = heard[0]
    assert (b.version, b.day) == (1, 0) and np.isfinite(b.values).all()
    assert b.values[:, 1].tolist() == [0.0, 1.0, 1.0, 0.0] and b.values[1, 0] == 0 and b.values[2, 0] == 0
    assert b.values[0, 0] > 0 and b.values[3, 0] > 0  # a cold start orders
    assert agent._diag.counters["held_rows"] == 2


@pytest.mark.timeout(300)
def test_cogol_up_fleet_records_a_bag_that_cogol_report_reads(tmp_path):
    """`cogol up AGENT --fleet generate:...` runs the fleet stack as processes and records it; `cogol report` of the
    bag gives the aggregate page, the worst series and, with --series, one series day by day."""
    bag, out = tmp_path / "bag", tmp_path / "report"
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    up = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", LEARNED, "--fleet", "generate:2,4,45,3,1,1",
                         "--record", str(bag), "--namespace", "/fleet_test"], cwd=ROOT, env=env, capture_output=True,
                        text=True, timeout=200)
    assert up.returncode == 0, up.stdout[-2000:] + up.stderr[-3000:]
    assert "fleet: profit" in up.stdout
    rep = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "report", str(bag), "--out", str(out),
                          "--series", "W1/SKU00002"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=100)
    assert rep.returncode == 0, rep.stdout[-2000:] + rep.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    fleet = report["fleet"]
    assert fleet["days"] == 45 and fleet["series"] == 8 and set(fleet["warehouses"]) == {"W1", "W2"}
    assert set(fleet["total"]) >= {"profit", "fill_rate", "lost_units", "stock_value"}
    worst = fleet["worst"]
    assert worst and worst[0]["profit_per_day"] == min(w["profit_per_day"] for w in worst)
    one = fleet["one_series"]
    assert one["id"] == "W1/SKU00002" and len(one["days"]["sales"]) == sum(one["active"])
    assert "W1/SKU00002" in rep.stdout and (out / "report.png").is_file()


def test_the_fleet_flag_plans_the_fleet_nodes_for_cogol_up_and_the_launch_file(tmp_path):
    """`cogol up AGENT --fleet FILE` and `ros2 launch ... fleet:=FILE` describe the same processes: a recorder (with
    record), one fleet agent and the fleet sim (its exit ends the stack), the economics from --env-arg; a fleet of
    a non-lost-sales agent or a missing company is refused before anything starts."""
    from cogol_bringup.stack import StackConfig, launch_config, plan

    bag = str(tmp_path / "bag")
    cfg = StackConfig(LEARNED, fleet="generate:2,3,30", record=bag, env_kwargs={"lead_time": 3, "penalty": 0.9})
    steps = dict(plan(cfg))
    assert list(steps) == ["recorder", "fleet_agent", "sim_node"]
    sim = " ".join(steps["sim_node"])
    assert "fleet_sim" in sim and "-p fleet:=generate:2,3,30" in sim and "lead_time:=3" in sim and "penalty:=0.9" in sim
    assert "agent:=" + LEARNED in " ".join(steps["fleet_agent"]) and "wait_for:=fleet_action:2" in steps["fleet_agent"]
    launched = launch_config({"agent": LEARNED, "fleet": "generate:2,3,30", "record": bag,
                              "env_kwargs": '{"lead_time": 3, "penalty": 0.9}'})
    assert dict(plan(launched)) == steps
    with pytest.raises(ValueError, match="not a lost-sales agent"):
        StackConfig(str(ASSETS / "inventory_ewma.json"), fleet="generate:2,3,30")
    with pytest.raises(ValueError, match="no company file"):
        StackConfig(LEARNED, fleet=str(tmp_path / "none.csv"))
