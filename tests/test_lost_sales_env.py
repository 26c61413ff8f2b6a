"""The lost-sales problem as a CS-MDP env (cogol_ros.envs.lost_sales_env): cold starts, what the agent sees
(last period's demand, or sales and a stock-out flag), the plant's dynamics through the gym API, and replays."""
import warnings

import numpy as np
import pytest

from cogol_ros.envs.csmdp import ReplaySource
from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.envs.lost_sales_env import LostSalesEnv, LostSalesVec, draw, model_of, z_of


def base_stock(obs, level):
    s = obs["state"]
    return np.maximum(level - (s[:, 0] + s[:, 1:10].sum(-1)), 0)[:, None]


def test_a_cold_start_has_no_stock_and_the_situation_of_an_empty_shelf():
    env = LostSalesVec(3, lead_time=3, lost_sales_penalty=10.0)
    obs, info = env.reset(seed=0)
    assert env.spec_.state_names[:2] == ("onhand", "in_transit_1") and env.spec_.state_dim == 13
    np.testing.assert_array_equal(obs["state"][:, :10], 0.0)
    np.testing.assert_array_equal(obs["state"][:, 10:], [[3, 10, 1]] * 3)
    np.testing.assert_array_equal(obs["situation"], [[0, 1, 1, 0]] * 3)  # no sales, stocked out, cycle 1, pos 0
    assert env.spec_.situation_names == ("sales", "stockout", "cycle_length", "cycle_position")


@pytest.mark.parametrize("observation", ["censored", "demand"])
def test_the_env_steps_the_plant_and_shows_last_periods_sales_or_demand(observation):
    d = DemandModel.stationary("geometric", 8.0).sample((4, 60), np.random.default_rng(1))
    env = LostSalesVec(4, lead_time=2, lost_sales_penalty=5.0, observation=observation, autoreset=False)
    obs, _ = env.reset(seed=1, options={"situation_source": ReplaySource(d[:, :, None])})
    plant = LostSalesBatch(4, 2, 5.0)
    for t in range(60):
        a = base_stock(obs, 25)
        obs, reward, term, trunc, info = env.step(a)
        out = plant.step(a[:, 0].astype(np.int64), d[:, t])
        np.testing.assert_array_equal(info["demand"], d[:, t])
        np.testing.assert_allclose(reward, -out.cost)
        np.testing.assert_array_equal(obs["state"][:, 0], plant.onhand)
        if observation == "censored":
            np.testing.assert_array_equal(obs["situation"][:, 0], out.sales)
            np.testing.assert_array_equal(obs["situation"][:, 1], out.stockout)
            hidden = out.stockout & (out.demand > out.sales)
            assert np.all(obs["situation"][hidden, 0] < info["demand"][hidden])  # censored: demand only in info
        else:
            np.testing.assert_array_equal(obs["situation"][:, 0], d[:, t])
    assert not term.any() and not trunc.any()


def test_orders_are_whole_units_within_the_bound():
    env = LostSalesVec(2, lead_time=0, max_order=20, autoreset=False)
    env.reset(seed=2)
    _, _, _, _, info = env.step(np.array([[3.6], [99.0]]))
    np.testing.assert_array_equal(info["ordered"], [4, 20])


def test_cyclic_demand_follows_the_known_cycle_position():
    model = DemandModel("poisson", (2.0, 30.0, 10.0))
    env = LostSalesVec(2000, z=np.array(z_of(model)), lead_time=1, observation="demand", autoreset=False)
    obs, _ = env.reset(seed=3)
    seen = []
    for t in range(6):
        assert np.all(obs["situation"][:, -2] == 3) and np.all(obs["situation"][:, -1] == t % 3)
        obs, _, _, _, info = env.step(np.zeros((2000, 1)))
        seen.append(info["demand"].mean())
    np.testing.assert_allclose(seen, [2, 30, 10, 2, 30, 10], rtol=0.08)


def test_episodes_end_by_truncation_and_restart_cold():
    env = LostSalesVec(2, lead_time=1, episode_length=5)
    obs, _ = env.reset(seed=4)
    for _ in range(5):
        obs, _, term, trunc, info = env.step(np.full((2, 1), 9.0))
    assert trunc.all() and not term.any() and "final_obs" in info
    np.testing.assert_array_equal(obs["state"][:, :10], 0.0)  # the new episode starts cold


def test_censored_situations_cannot_be_generated_without_a_policy():
    env = LostSalesVec(1)
    with pytest.raises(ValueError, match="depend on the orders"):
        env.process.sample(env.z, 5, np.random.default_rng(0))
    demand_mode = LostSalesVec(1, observation="demand")
    seqs = demand_mode.process.sample(np.array([z_of(DemandModel("poisson", (5.0, 9.0)))]), 6,
                                      np.random.default_rng(0))
    np.testing.assert_array_equal(seqs[0, :, -1], [0, 1, 0, 1, 0, 1])


def test_z_rows_round_trip_and_bad_ones_are_refused():
    for model in (DemandModel.stationary("geometric", 10.0), DemandModel("negative_binomial", (3.0, 7.0), 2.0)):
        assert model_of(z_of(model)) == model
    with pytest.raises(ValueError, match="family must be"):
        model_of([7.0, 0.0, 1.0] + [5.0] * 7)
    with pytest.raises(ValueError, match="lead_time"):
        LostSalesVec(1, lead_time=11)
    with pytest.raises(ValueError, match="observation"):
        LostSalesVec(1, observation="sales")


def test_vectorised_draws_have_each_rows_mean():
    z = np.array([z_of(DemandModel.stationary("poisson", 3.0)), z_of(DemandModel.stationary("geometric", 10.0)),
                  z_of(DemandModel.stationary("negative_binomial", 6.0, 1.5))])
    rng = np.random.default_rng(5)
    d = np.stack([draw(z, np.zeros(3), rng) for _ in range(20000)])
    np.testing.assert_allclose(d.mean(0), [3, 10, 6], rtol=0.03)


def test_the_single_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    check_env(LostSalesEnv(), skip_render_check=True)


def test_lost_sales_is_its_own_env_by_name_and_gym_id():
    import gymnasium as gym

    import cogol_ros  # noqa: F401  (registers the ids)
    from cogol_ros.envs import ENVS, get_spec, make_vec
    from cogol_ros.envs.inventory import InventoryVec

    assert ENVS["lost_sales"].gym_id == "cogol/LostSales-v0"
    vec = make_vec("lost_sales", num_envs=2, lead_time=5, observation="demand")
    assert isinstance(vec, LostSalesVec) and vec.plant.lead_time.tolist() == [5, 5]
    spec = get_spec("lost_sales")
    assert spec.name == "lost_sales" and spec.situation_names == ("sales", "stockout", "cycle_length", "cycle_position")
    assert type(make_vec("inventory", num_envs=2)) is InventoryVec
    env = gym.make("cogol/LostSales-v0", z_set="test", lost_sales_penalty=10.0)
    obs, _ = env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([0.0]))
    assert reward == -10.0 * info["demand"]  # cold start, nothing on hand: all of it is lost
    with pytest.raises(TypeError):  # the seasonal warehouse has no model kwarg any more: no LostSalesVec from it
        gym.make("cogol/Inventory-v0", model="lost_sales")


def test_the_old_spelling_inventory_model_lost_sales_makes_the_lost_sales_env_with_a_warning(monkeypatch):
    from cogol_ros import envs
    from cogol_ros.envs import get_spec, make_vec, resolve_env

    monkeypatch.setattr(envs, "_warned", set())
    with pytest.warns(FutureWarning, match="old spelling of env 'lost_sales'"):
        vec = make_vec("inventory", num_envs=2, model="lost_sales", lead_time=5, observation="demand")
    assert isinstance(vec, LostSalesVec) and vec.plant.lead_time.tolist() == [5, 5]
    assert get_spec("inventory", model="lost_sales") == get_spec("lost_sales")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per process: the second read says nothing
        assert resolve_env("inventory", {"model": "lost_sales", "lead_time": 3}) == ("lost_sales", {"lead_time": 3})
    with pytest.warns(FutureWarning, match="old spelling of env 'inventory'"):
        assert resolve_env("inventory", {"model": "seasonal", "num_skus": 2}) == ("inventory", {"num_skus": 2})
    assert resolve_env("inventory", {"num_skus": 2}) == ("inventory", {"num_skus": 2})  # the new spelling as it is
    with pytest.raises(ValueError, match="model='poisson' is not an env; the envs are tracking, cheetah-goal, "
                                         "inventory, lost_sales"):
        make_vec("inventory", model="poisson")
    with pytest.raises(ValueError, match="model='seasonal' names the inventory env"):
        get_spec("lost_sales", model="seasonal")


def test_a_wrong_env_kwarg_name_is_a_clear_error():
    from cogol_ros.envs import get_spec, make_vec

    with pytest.raises(ValueError, match=r"^lost_sales: unknown env kwarg\(s\) p; valid: lead_time, lost_sales_penalty"):
        get_spec("lost_sales", p=10)
    with pytest.raises(ValueError, match=r"^lost_sales: unknown env kwarg\(s\) p; valid: z, z_set, .*lost_sales_penalty"):
        make_vec("lost_sales", num_envs=1, p=10)
    with pytest.raises(ValueError, match=r"^inventory: unknown env kwarg\(s\) lead; valid: num_skus, lead_time"):
        get_spec("inventory", lead=3)
    with pytest.raises(ValueError, match=r"^inventory: unknown env kwarg\(s\) observation; valid: z, z_set"):
        make_vec("inventory", observation="censored")  # a lost-sales kwarg on the seasonal warehouse
