"""The fleet (cogol_ros/inventory/fleet.py): one lost-sales agent over a company's series, joining and leaving, the
blocks that make a shard's replay the full run's, KPIs per series, warehouse and total, and `cogol backtest
--warehouse-column`."""
import datetime as dt
import json

import numpy as np
import pytest

from cogol_ros.data.company import CompanyHistory, company_history, generate_company, write_company_csv
from cogol_ros.inventory import fleet
from cogol_ros.inventory import history_replay as hr
from cogol_ros.inventory.agent_files import load_agent_file

RULE = "cogol_ros/assets/lost_sales_estimated.json"
LEARNED = "cogol_ros/assets/lost_sales_scaled.safetensors"
ECON = hr.Economics(warmup=5)


@pytest.fixture(scope="module", params=[RULE, LEARNED], ids=["rule", "learned"])
def agent(request):
    return load_agent_file(request.param)


def _company(q, active=None, stockout=None, series=None):
    q = np.asarray(q, dtype=np.float64)
    days, n = q.shape
    active = np.ones_like(q, dtype=bool) if active is None else np.asarray(active)
    series = series or tuple((f"W{j % 2}", f"S{j}") for j in range(n))
    dates = tuple(dt.date(2024, 1, 1) + dt.timedelta(days=i) for i in range(days))
    return CompanyHistory(tuple(series), dates, np.where(active, q, 0.0), stockout, active)


def test_a_company_whose_series_span_the_history_replays_as_history_replay_does(agent):
    c = generate_company(2, 4, 60, seed=4)
    run = fleet.fleet_replay(agent, c, ECON)
    demand, _, _ = hr.replay_demand(c.quantity, None)
    ref = hr.replay(agent, demand, ECON)
    for k in ref:
        np.testing.assert_array_equal(run[k], ref[k], err_msg=k)
    assert run["ordered"].sum() > 0


def test_a_series_that_joins_and_leaves_runs_from_a_cold_start_on_its_own_days(agent):
    c = generate_company(1, 3, 50, seed=5)
    active = c.active.copy()
    active[:12, 1] = False   # series 1 joins on day 12 ...
    active[40:, 1] = False   # ... and leaves after day 39
    active[30:, 2] = False   # series 2 leaves after day 29
    c = _company(c.quantity, active, series=c.series)
    run = fleet.fleet_replay(agent, c, ECON)
    alone = hr.replay(agent, np.rint(c.quantity[12:40, 1])[None].astype(np.int64), ECON)
    for k in alone:
        np.testing.assert_array_equal(run[k][1, 12:40], alone[k][0], err_msg=k)
    outside = ~c.active.T
    assert not run["ordered"][outside].any() and not run["sales"][outside].any() and not run["lost"][outside].any()
    sums = fleet.series_sums(run, c, ECON)
    assert sums["scored_days"].tolist() == [50 - 5, 28 - 5, 30 - 5]


def test_a_shard_of_whole_blocks_replays_as_in_the_full_run(agent):
    c = generate_company(2, 6, 40, seed=6, joins=3, leaves=2)
    full = fleet.fleet_replay(agent, c, ECON, block=4)
    for part in fleet.shard_blocks(c, 4, 2):
        shard = fleet.fleet_replay(agent, c, ECON, series=part, block=4)
        for k in fleet.RECORDED:
            np.testing.assert_array_equal(shard[k], full[k][part], err_msg=k)


def test_a_series_with_bad_data_is_held_reported_and_loses_no_other_series(tmp_path, agent):
    h = generate_company(2, 3, 40, seed=7)
    path = tmp_path / "c.csv"
    write_company_csv(h, path)
    lines = path.read_text().splitlines()
    bad = next(i for i, line in enumerate(lines) if ",W2,SKU00002," in line and i > 30)
    lines[bad] = lines[bad].rsplit(",", 1)[0] + ",-4"
    path.write_text("\n".join(lines) + "\n")
    c = company_history(path)
    assert list(c.problems) == [("W2", "SKU00002")] and f"line {bad + 1}" in c.problems[("W2", "SKU00002")]
    run = fleet.fleet_replay(agent, c, ECON)
    j = c.series.index(("W2", "SKU00002"))
    assert not run["ordered"][j].any()
    k = fleet.fleet_kpis(run, c, ECON)
    assert k["series"]["W2/SKU00002"] == {"excluded": c.problems[("W2", "SKU00002")]}
    assert k["total"]["excluded"] == 1 and k["warehouses"]["W2"]["excluded"] == 1
    clean = fleet.fleet_replay(agent, h, ECON, block=1)  # blocks of one series: each series alone
    alone = fleet.fleet_replay(agent, c, ECON, block=1)
    others = [i for i in range(h.num_series) if i != j]
    np.testing.assert_array_equal(alone["profit"][others], clean["profit"][others])


def test_kpis_per_series_warehouse_and_total_add_up():
    # two series of one warehouse, one of another; hand-made outcomes
    c = _company(np.ones((6, 3)), active=np.array([[1, 1, 0]] * 3 + [[1, 1, 1]] * 3, dtype=bool),
                 series=(("A", "x"), ("A", "y"), ("B", "z")))
    run = {"profit": np.arange(18, dtype=float).reshape(3, 6), "sales": np.ones((3, 6)), "lost": np.zeros((3, 6)),
           "demand": np.ones((3, 6)), "onhand": np.full((3, 6), 2.0), "stockout": np.zeros((3, 6), dtype=bool),
           "ordered": np.ones((3, 6))}
    run["sales"][0, 5], run["lost"][0, 5] = 0, 1
    k = fleet.fleet_kpis(run, c, hr.Economics(warmup=2))
    x, z = k["series"]["A/x"], k["series"]["B/z"]
    assert x["scored_days"] == 4 and x["profit"] == 2 + 3 + 4 + 5 and x["profit_per_day"] == 3.5
    assert x["fill_rate"] == 0.75 and x["lost_units"] == 1 and x["stock_value"] == 2
    assert z["scored_days"] == 1 and z["profit"] == 17  # joined on day 3, scored from day 5
    a = k["warehouses"]["A"]
    assert a["profit"] == 14 + (8 + 9 + 10 + 11) and a["profit_per_day"] == 3.5 + 9.5 and a["fill_rate"] == 7 / 8
    t = k["total"]
    assert t["profit"] == a["profit"] + 17 and t["series"] == 3 and t["stock_value"] == 6


def test_sold_out_days_are_imputed_over_a_series_own_days():
    rng = np.random.default_rng(0)
    q = rng.poisson(6, (40, 2)).astype(float)
    flags = rng.random((40, 2)) < 0.25
    active = np.ones((40, 2), dtype=bool)
    active[:15, 1] = False
    c = _company(q, active, np.where(active, flags, False))
    demand, imputed, _ = fleet.fleet_demand(c)
    own, n_own, _ = hr.replay_demand(q[15:, 1:], flags[15:, 1:])
    np.testing.assert_array_equal(demand[1, 15:], own[0])
    assert not demand[1, :15].any() and imputed == flags[:, 0].sum() + n_own
    assert (demand[flags.T & active.T] >= q.T[flags.T & active.T]).all()


def test_fleet_plant_inactive_rows_meet_nothing_and_join_cold():
    p = fleet.FleetPlant(3, hr.Economics(lead_time=1), width=2)
    p.join([0, 1])
    o = p.step(np.array([5, 4, 9]), np.array([1, 1, 7]))
    assert o.ordered.tolist() == [5, 4, 0] and o.demand.tolist() == [1, 1, 0]
    assert p.state()[:, 0].tolist() == [5, 4, 0] and p.state().shape == (3, 6)
    p.join([0])
    assert p.state()[0, 0] == 0
    o = p.step(np.array([np.nan, 2, 0]), np.array([0, 0, 0]))
    assert o.ordered[0] == 0 and p.held.tolist() == [1, 0, 0]


def test_backtest_command_on_a_company_file(tmp_path):
    from cogol_ros.cli import main

    h = generate_company(2, 3, 60, seed=8, joins=1, leaves=1)
    path = tmp_path / "c.csv"
    write_company_csv(h, path)
    out = tmp_path / "bt.json"
    assert main(["backtest", str(path), RULE, LEARNED, "--warehouse-column", "warehouse", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["plant"] == "lost_sales_fleet" and r["series"] == 6 and r["joined"] == 1 and r["left"] == 1
    learned = r["policies"]["lost_sales_scaled"]
    assert set(learned["warehouses"]) == {"W1", "W2"} and len(learned["series"]) == 6
    assert learned["paired_vs_reference"]["unit"] == "series"
    run = fleet.fleet_replay(LEARNED, h, hr.Economics())
    assert learned["total"] == fleet.fleet_kpis(run, h, hr.Economics())["total"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ray_shards_with_a_killed_worker_equal_the_local_run(tmp_path):
    """A local Ray cluster; the first attempt of one shard kills its worker; Ray reruns it; the sums equal local."""
    ray = pytest.importorskip("ray")
    c = generate_company(2, 5, 40, seed=9, joins=2)
    marker = tmp_path / "killed"

    def dying_shard(agent_file, company, econ, block, cycle):
        import os

        from cogol_ros.inventory.fleet import shard_sums

        if company.index[0] == 0 and not os.path.exists(marker):
            open(marker, "w").close()
            os._exit(1)
        return shard_sums(agent_file, company, econ, block, cycle)

    try:
        got = {RULE: fleet.ray_series_sums("local", RULE, c, ECON, block=4, task=dying_shard),
               LEARNED: fleet.ray_series_sums("local", LEARNED, c, ECON, block=4)}  # tasks: one torch thread
    finally:
        ray.shutdown()
    assert marker.exists()
    for path, sums in got.items():
        local = fleet.series_sums(fleet.fleet_replay(path, c, ECON, block=4), c, ECON)
        for k in fleet.SUMS:
            np.testing.assert_array_equal(sums[k], local[k], err_msg=f"{path}: {k}")


def test_a_stream_that_joins_again_starts_cold_in_its_new_batch(agent):
    econ = hr.Economics()
    fa = fleet.FleetAgent(agent, 3, block=8)
    plant = fleet.FleetPlant(3, econ, hr.agent_lead_slots(agent) - 1)
    fa.join([0, 1, 2])
    plant.join([0, 1, 2])
    situation = fleet.first_situation(3)
    for t in range(12):
        o = plant.step(fa.step(plant.state(), situation), np.array([5, 9, 2]))
        situation = fleet.next_situation(o, t)
    fa.leave([0])
    fa.join([0])
    plant.join([0])
    situation[0] = fleet.first_situation(1)[0]
    fresh = agent.with_streams(1)
    fresh.reset()
    assert fa.step(plant.state(), situation)[0] == fresh.step(plant.state()[:1], situation[:1])[0, 0]
    assert fa.step(plant.state(), situation)[1] > 0  # the others go on
