"""The scale-free online CBS rule against CBS tuned with the true demand, and its deployable face."""
import numpy as np
import pytest

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.inventory.estimated_cbs import EstimatedCBS, EstimatedCBSConfig, run_estimated_cbs
from cogol_ros.inventory.lost_sales_rules import simulate_cbs, tune_cbs_at_scale, tune_rules
from cogol_ros.inventory.rules import make_rule


def test_scaled_search_finds_the_grid_optimum():
    model = DemandModel.stationary("poisson", 8.0)
    tune = model.sample((32, 600), np.random.default_rng(0))
    select = model.sample((32, 600), np.random.default_rng(1))
    grid = tune_rules(model, 2, 1.0, 9.0, tune, select, 100)["capped_base_stock"]
    s, r, _ = tune_cbs_at_scale(tune, 2, 1.0, 9.0, 100)
    cost = simulate_cbs(select, 2, 1.0, 9.0, [s, grid.level], [r, grid.cap], 100).mean_cost
    assert cost[0] <= cost[1] * 1.005


@pytest.mark.parametrize("family,mean,lead,within", [("poisson", 10.0, 3, 0.015), ("poisson", 2000.0, 3, 0.05),
                                                      ("negative_binomial", 40.0, 12, 0.10)])
def test_near_cbs_with_the_true_demand(family, mean, lead, within):
    model = DemandModel.stationary(family, mean, 3.0 if family == "negative_binomial" else None)
    s, r, _ = tune_cbs_at_scale(model.sample((32, 1000), np.random.default_rng(0)), lead, 1.0, 10.0, 100)
    demand = model.sample((12, 1000), np.random.default_rng(1))
    cbs = simulate_cbs(demand, lead, 1.0, 10.0, [s], [r], 0, horizons=(1000,)).profit_prefix[1000][0].mean()
    ours = run_estimated_cbs(demand, lead, 1.0, 10.0, (1000,))[1000].mean()
    assert ours >= (1 - within) * cbs


def test_deployed_rule_orders_as_the_batch_rule():
    """The rule file's agent, stepped on the env's (state, situation) messages, orders what the batch rule does."""
    lead, p = 2, 6.0
    demand = DemandModel.stationary("geometric", 9.0).sample((3, 60), np.random.default_rng(4))
    agent = make_rule("lost-sales-estimated-cbs", EstimatedCBSConfig().to_dict(),
                      {"observation": "censored", "max_order": 10 ** 6}, num_streams=3)
    ref = EstimatedCBS(3, lead, p, 1.0)
    a, b = LostSalesBatch(3, lead, p, 1.0), LostSalesBatch(3, lead, p, 1.0)
    situation = np.column_stack([np.zeros(3), np.ones(3), np.ones(3), np.zeros(3)])  # a cold start's
    for t in range(60):
        q = agent.step(a.features(), situation)[:, 0]
        q_ref = ref.order(b.position)
        np.testing.assert_array_equal(q, q_ref)
        out, out_ref = a.step(q.astype(np.int64), demand[:, t]), b.step(q_ref, demand[:, t])
        ref.observe(out_ref.sales, out_ref.stockout)
        situation = np.column_stack([out.sales, out.stockout, np.ones(3), np.zeros(3)])
