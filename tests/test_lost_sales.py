"""The standard lost-sales problem: timing, costs, censoring, demand families, the rules' simulator, Kaplan-Meier
and the online rule (cogol_ros.envs.lost_sales, envs.demand_families, inventory.lost_sales_rules, kaplan_meier,
online_cbs)."""
import numpy as np
import pytest

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.inventory.kaplan_meier import KaplanMeier
from cogol_ros.inventory.lost_sales_benchmark import INSTANCES, PUBLISHED_ONLINE, TED_ORDER, ZIPKIN_2008
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, simulate_cbs, simulate_myopic, tune_rules
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, run_online_cbs


# -- the period's timing ----------------------------------------------------------------------------

def test_an_order_arrives_lead_time_periods_later_before_that_periods_demand():
    b = LostSalesBatch(1, 2, 5.0, 1.0)
    out = b.step(np.array([7]), np.array([0]))  # t = 0: ordered, nothing on hand
    assert (out.onhand[0], b.onhand[0], b.position[0]) == (0, 0, 7)
    b.step(np.array([0]), np.array([3]))  # t = 1: still in transit, demand 3 lost
    assert b.onhand[0] == 7  # arrives at the start of t = 2
    out = b.step(np.array([0]), np.array([3]))  # t = 2: sold from the arrival
    assert (out.sales[0], out.lost[0], out.onhand[0]) == (3, 0, 4)


def test_lead_time_zero_sells_the_order_in_the_same_period():
    b = LostSalesBatch(1, 0, 5.0, 1.0)
    out = b.step(np.array([4]), np.array([6]))
    assert (out.sales[0], out.lost[0], out.onhand[0], bool(out.stockout[0])) == (4, 2, 0, True)


def test_the_order_is_placed_on_the_position_before_demand_is_known():
    """Base-stock at S = 10 with L = 1: each order replaces the position's last sales; the period's demand
    (unknown when ordering) cannot change that period's order."""
    d = np.array([[3, 9, 0, 5]])
    b = LostSalesBatch(1, 1, 5.0, 1.0)
    orders = []
    for t in range(4):
        q = np.maximum(10 - b.position, 0)
        orders.append(int(q[0]))
        b.step(q, d[:, t])
    assert orders == [10, 0, 9, 0]  # t = 1: nothing sold at t = 0 (nothing on hand), t = 2: 9 sold at t = 1


def test_cost_and_profit_count_the_end_of_period_stock_and_the_lost_units():
    b = LostSalesBatch(3, 0, np.array([5.0, 10.0, 2.0]), np.array([1.0, 2.0, 0.5]))
    out = b.step(np.array([10, 4, 7]), np.array([6, 9, 7]))
    np.testing.assert_array_equal(out.onhand, [4, 0, 0])
    np.testing.assert_array_equal(out.lost, [0, 5, 0])
    np.testing.assert_allclose(out.cost, [1.0 * 4, 10.0 * 5, 0.0])
    np.testing.assert_allclose(out.profit, [5 * 6 - 4, 10 * 4 - 0, 2 * 7])
    np.testing.assert_allclose(out.profit, np.array([5.0, 10.0, 2.0]) * out.demand - out.cost)


def test_stockout_flag_marks_censored_sales_and_sales_never_exceed_demand_or_stock():
    rng = np.random.default_rng(3)
    b = LostSalesBatch(200, 2, 5.0)
    for _ in range(50):
        available = b.onhand.copy()
        q = rng.integers(0, 20, 200)
        if b.lead_time[0] == 0:
            available += q
        out = b.step(q, rng.poisson(10, 200))
        np.testing.assert_array_equal(out.sales, np.minimum(available, out.demand))
        np.testing.assert_array_equal(out.stockout, out.sales == available)
        assert np.all(out.sales[~out.stockout] == out.demand[~out.stockout])  # no stock-out: sales are demand
        assert np.all(out.demand[out.stockout] >= out.sales[out.stockout])


def test_rows_with_their_own_lead_time_and_costs_equal_separate_batches():
    rng = np.random.default_rng(4)
    lts, ps = np.array([0, 1, 3, 10]), np.array([5.0, 10.0, 19.0, 4.0])
    mixed = LostSalesBatch(4, lts, ps, 1.0)
    alone = [LostSalesBatch(1, int(lt), float(p), 1.0) for lt, p in zip(lts, ps)]
    for _ in range(30):
        q, d = rng.integers(0, 15, 4), rng.poisson(8, 4)
        out = mixed.step(q, d)
        for i, b in enumerate(alone):
            o = b.step(q[i:i + 1], d[i:i + 1])
            assert o.cost[0] == out.cost[i] and b.position[0] == mixed.position[i]
    assert mixed.features().shape == (4, 10 + 3)
    np.testing.assert_array_equal(mixed.features()[:, -3:], np.column_stack([lts, ps, np.ones(4)]))


def test_features_pad_the_pipeline_and_set_state_refuses_orders_past_a_lead_time():
    b = LostSalesBatch(2, np.array([1, 3]), 5.0)
    b.step(np.array([4, 6]), np.array([0, 0]))
    f = b.features()
    np.testing.assert_array_equal(f[0, :10], [4] + [0] * 9)  # L = 1: arrived, nothing in transit
    np.testing.assert_array_equal(f[1, :10], [0, 0, 6] + [0] * 7)  # L = 3: due in 2 periods
    with pytest.raises(ValueError, match="slots its lead time does not use"):
        b.set_state(np.array([0, 0]), np.array([[1] + [0] * 8, [0] * 9]))


@pytest.mark.parametrize("bad", [dict(lead_time=11), dict(lead_time=1.5), dict(lost_sales_penalty=0.0),
                                 dict(holding_cost=-1.0)])
def test_bad_parameters_are_refused(bad):
    kwargs = {"n": 2, "lead_time": 1, "lost_sales_penalty": 5.0, "holding_cost": 1.0, **bad}
    with pytest.raises(ValueError):
        LostSalesBatch(**kwargs)


def test_fractional_or_negative_orders_are_refused():
    b = LostSalesBatch(1, 1, 5.0)
    for q in (np.array([1.5]), np.array([-1])):
        with pytest.raises(ValueError, match="orders must be integers"):
            b.step(q, np.array([1]))


# -- demand ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", [DemandModel.stationary("poisson", 10.0), DemandModel.stationary("geometric", 10.0),
                                   DemandModel.stationary("negative_binomial", 6.0, 2.5)])
def test_families_have_their_mean_and_variance(model):
    d = model.sample((400, 500), np.random.default_rng(5))
    assert d.min() == 0 and d.dtype == np.int64
    assert abs(d.mean() - model.mean()) < 0.03 * model.mean()
    assert abs(d.var() - model.variance()) < 0.05 * model.variance()
    pmf = model.pmf(400)
    assert pmf.sum() == pytest.approx(1.0)
    assert np.arange(400) @ pmf == pytest.approx(model.mean(), rel=1e-6)


def test_geometric_mean_ten_has_variance_110_and_cyclic_means_follow_the_columns():
    assert DemandModel.stationary("geometric", 10.0).variance() == pytest.approx(110.0)
    m = DemandModel("poisson", (2.0, 20.0, 8.0))
    d = m.sample((3000, 9), np.random.default_rng(6), phase=1)
    np.testing.assert_allclose(d.mean(0), [20, 8, 2, 20, 8, 2, 20, 8, 2], rtol=0.05)


@pytest.mark.parametrize("bad", [dict(family="normal", means=(5.0,)), dict(family="poisson", means=()),
                                 dict(family="poisson", means=(1.0,) * 8), dict(family="poisson", means=(-1.0,)),
                                 dict(family="negative_binomial", means=(5.0,)),
                                 dict(family="poisson", means=(5.0,), dispersion=2.0)])
def test_bad_demand_models_are_refused(bad):
    with pytest.raises(ValueError):
        DemandModel(**bad)


# -- the rules' simulator ------------------------------------------------------------------------------

@pytest.mark.parametrize("lead_time", [0, 1, 4])
def test_the_grid_simulator_gives_the_batch_dynamics_costs(lead_time):
    """simulate_cbs (ring buffer, many candidates) and LostSalesBatch stepping the same rules agree exactly."""
    d = DemandModel.stationary("geometric", 6.0).sample((40, 300), np.random.default_rng(7))
    levels, caps = np.array([30, 25, NO_LIMIT]), np.array([NO_LIMIT, 7, 5])
    run = simulate_cbs(d, lead_time, 1.0, 9.0, levels, caps, warmup=50, horizons=(100, 300))
    for c, (s, r) in enumerate(zip(levels, caps)):
        b = LostSalesBatch(40, lead_time, 9.0, 1.0)
        cost, profit = np.zeros(40), np.zeros(40)
        for t in range(300):
            out = b.step(np.minimum(np.maximum(s - b.position, 0), r), d[:, t])
            cost += out.cost if t >= 50 else 0.0
            profit += out.profit
            if t + 1 == 100:
                np.testing.assert_allclose(run.profit_prefix[100][c], profit / 100)
        np.testing.assert_allclose(run.cost[c], cost / 250)
        np.testing.assert_allclose(run.profit_prefix[300][c], profit / 300)


def test_myopic_reproduces_zipkins_published_cost():
    """Zipkin (2008) Table 3(a): Poisson mean 5, p = 4, L = 4, myopic 5.06 (rounded to 0.01)."""
    inst = ZIPKIN_2008["instance"]
    d = inst.demand.sample((100, 2100), np.random.default_rng(8))
    run = simulate_myopic(d, inst.demand, inst.lead_time, inst.holding, inst.penalty, warmup=100)
    se = run.cost[0].std(ddof=1) / 10
    assert abs(run.mean_cost[0] - ZIPKIN_2008["myopic"]) < 0.005 + 4 * se, (run.mean_cost[0], se)


def test_tuned_cbs_beats_base_stock_and_constant_order_where_the_literature_says_it_does():
    """Xin (2021): with a long lead time CBS is cheaper than both the base-stock and constant-order policies."""
    inst = INSTANCES["p5-L7-geometric"]
    rng = np.random.default_rng(9)
    tune, select = inst.demand.sample((40, 1100), rng), inst.demand.sample((200, 1100), rng)
    t = tune_rules(inst.demand, inst.lead_time, inst.holding, inst.penalty, tune, select, warmup=100)
    assert t["capped_base_stock"].tuning_cost < t["base_stock"].tuning_cost
    assert t["capped_base_stock"].tuning_cost < t["constant_order"].tuning_cost
    assert t["constant_order"].cap < inst.mean  # a constant order at or above the mean piles up stock


# -- Kaplan-Meier and the online rule -------------------------------------------------------------------

def test_kaplan_meier_is_the_empirical_distribution_without_censoring():
    km = KaplanMeier(1, 10)
    for x in (1, 2, 2, 3, 7):
        km.add(np.array([x]), np.array([False]))
    np.testing.assert_allclose(km.pmf()[0], np.bincount([1, 2, 2, 3, 7], minlength=10) / 5)


def test_kaplan_meier_product_limit_with_censored_sales():
    """Events 1, 3, 4; stock-outs at 2 and 3 (demand >= 2, >= 3). At risk at v = 1: all 5; v = 2: the events 3, 4
    and the stock-out at 3 (the one at 2 may be 2: out), no event; v = 3: the events 3 and 4; v = 4: the event 4."""
    km = KaplanMeier(1, 8)
    for x, c in ((1, False), (2, True), (3, False), (3, True), (4, False)):
        km.add(np.array([x]), np.array([c]))
    s1 = 1 - 1 / 5
    s3 = s1 * (1 - 1 / 2)
    np.testing.assert_allclose(km.pmf()[0], [0, 1 / 5, 0, s1 - s3, s3, 0, 0, 0])


def test_kaplan_meier_puts_the_unseen_tail_at_a_censored_maximum():
    """A stock-out at 5 says demand >= 5: the mass no event resolves goes to 5, the least the data allow."""
    km = KaplanMeier(1, 8)
    for x, c in ((2, False), (5, True)):
        km.add(np.array([x]), np.array([c]))
    np.testing.assert_allclose(km.pmf()[0], [0, 0, 0.5, 0, 0, 0.5, 0, 0])


def test_kaplan_meier_head_is_the_estimate_over_the_values_that_can_hold_mass():
    rng = np.random.default_rng(3)
    km = KaplanMeier(50, 256)
    assert km.head() is km  # nothing counted yet
    for _ in range(30):
        km.add(rng.poisson(rng.uniform(1, 20, 50)), rng.random(50) < 0.4)
    head, full = km.head(), km.pmf()
    assert head.support == km.top + 2 < 256
    np.testing.assert_allclose(head.pmf(), full[:, :head.support], rtol=0, atol=1e-15)
    assert np.all(full[:, head.support:] == 0)


def test_kaplan_meier_undoes_the_censoring_that_biases_sales():
    """Sales under a low base-stock understate demand; the product-limit estimate recovers its mean."""
    model = DemandModel.stationary("poisson", 10.0)
    d = model.sample((300, 400), np.random.default_rng(10))
    b, km = LostSalesBatch(300, 1, 5.0), KaplanMeier(300, 64)
    sold = []
    for t in range(400):
        out = b.step(np.maximum(19 - b.position, 0), d[:, t])
        km.add(out.sales, out.stockout)
        sold.append(out.sales)
    pooled = km.events.sum(0, keepdims=True), km.censored.sum(0, keepdims=True)
    pooled_km = KaplanMeier(1, 64)
    pooled_km.events, pooled_km.censored = pooled
    est = pooled_km.pmf()[0] @ np.arange(64)
    assert np.mean(sold) < 9.6  # the sales' mean is biased low
    assert abs(est - 10.0) < 0.15
    # the survival convention (a stock-out at x survives x, i.e. demand > x: a stock-out at x + 1 here) overstates
    survival_convention = KaplanMeier(1, 64)
    survival_convention.events = pooled[0]
    survival_convention.censored = np.concatenate([[[0]], pooled[1][:, :-1]], axis=1)
    biased = survival_convention.pmf()[0] @ np.arange(64)
    print(f"mean of sales {np.mean(sold):.2f}, product-limit {est:.2f}, survival convention {biased:.2f}")
    assert biased > 10.8


def test_the_online_rule_sees_only_sales_and_stockouts():
    """Raising demand where it already exceeded the stock changes nothing the rule observes (the same sales,
    the same stock-out flags), so every order is the same; the lost units grow, its profit does not."""
    d = DemandModel.stationary("poisson", 10.0).sample((30, 300), np.random.default_rng(11))
    cfg = OnlineCBSConfig(retune_at=(10, 40, 100), paths=2, sim_periods=80, sim_warmup=20)
    first = run_online_cbs(d, 3, 1.0, 5.0, (300,), cfg)
    batch, short = LostSalesBatch(30, 3, 5.0), np.zeros(d.shape, dtype=bool)
    for t in range(300):
        out = batch.step(first.orders[:, t], d[:, t])
        short[:, t] = out.lost > 0
    assert short.mean() > 0.02
    again = run_online_cbs(d + 50 * short, 3, 1.0, 5.0, (300,), cfg)
    np.testing.assert_array_equal(again.orders, first.orders)
    np.testing.assert_allclose(again.profit_prefix[300], first.profit_prefix[300])


def test_the_online_rule_learns_a_demand_far_from_its_prior():
    """Started from the protocol's prior (12 a period), on demand of mean 4 it ends near CBS tuned with the true
    distribution, and far from staying at the prior's CBS."""
    model = DemandModel.stationary("poisson", 4.0)
    d = model.sample((100, 1500), np.random.default_rng(12))
    cfg = OnlineCBSConfig(retune_at=(10, 20, 40, 80, 160, 320, 640), paths=4, sim_periods=200, sim_warmup=40)
    online = run_online_cbs(d, 2, 1.0, 10.0, (1500,), cfg)
    rng = np.random.default_rng(13)
    t = tune_rules(model, 2, 1.0, 10.0, model.sample((40, 1100), rng), model.sample((100, 1100), rng), 100)
    cbs = t["capped_base_stock"]
    ref = simulate_cbs(d, 2, 1.0, 10.0, [cbs.level, 36], [cbs.cap, 12], 0, (1500,)).profit_prefix[1500].mean(-1)
    assert ref[0] - online.profit_prefix[1500].mean() < 0.3 * (ref[0] - ref[1])


def test_the_benchmark_lists_the_16_instances_with_published_online_profits():
    assert len(TED_ORDER) == 16 and list(INSTANCES)[0] == "p5-L1-poisson" and list(INSTANCES)[-1] == "p10-L7-geometric"
    assert set(PUBLISHED_ONLINE) == set(INSTANCES)
    assert all(set(v) == {200, 500, 1000, 2000} for v in PUBLISHED_ONLINE.values())


def test_capped_base_stock_orders_up_to_the_level_at_most_the_cap_and_keeps_integers():
    from cogol_ros.envs.lost_sales import capped_base_stock

    level, position = np.array([10, 10, 3]), np.array([4, 12, 0])
    got = capped_base_stock(level, position, np.array([5, 5, 5]))
    np.testing.assert_array_equal(got, [5, 0, 3])
    assert got.dtype == np.int64
    np.testing.assert_array_equal(capped_base_stock(level, position), [6, 0, 3])  # no cap: plain base-stock


def test_read_state_names_the_parts_of_the_envs_state_by_its_names():
    from cogol_ros.envs.lost_sales import read_state
    from cogol_ros.envs.lost_sales_env import state_names

    names = state_names(4)
    s = np.arange(2 * len(names), dtype=np.float64).reshape(2, len(names))
    st = read_state(s)
    assert st.stock.shape == (2, 4) and names[:4] == ("onhand", "in_transit_1", "in_transit_2", "in_transit_3")
    np.testing.assert_array_equal(st.position, s[:, :4].sum(-1))
    np.testing.assert_array_equal(st.lead_time, s[:, names.index("lead_time")])
    np.testing.assert_array_equal(st.penalty, s[:, names.index("penalty")])
    np.testing.assert_array_equal(st.holding, s[:, names.index("holding")])
    assert st.lead_time.dtype == np.int64
