"""The training distribution of lost-sales problems (cogol_ros.envs.lost_sales_problems) and the env that draws
one per environment at each reset."""
import json

import numpy as np
import pytest

from cogol_ros.envs import get_spec, make_vec
from cogol_ros.envs.demand_families import FAMILIES
from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.envs.lost_sales_env import model_of
from cogol_ros.envs.lost_sales_problems import ProblemDistribution


def test_draws_cover_the_ranges_log_uniformly_and_are_valid_demand_processes():
    dist = ProblemDistribution()
    p = dist.sample(20_000, np.random.default_rng(0))
    z = p["z"]
    assert set(np.unique(z[:, 0]).astype(int)) == {0, 1, 2}
    assert set(np.unique(p["lead_time"])) == set(range(0, 11))
    assert p["lead_time"].dtype == np.int64
    cycle = z[:, 2].astype(int)
    assert set(np.unique(cycle)) == set(range(1, 8))
    assert abs(np.mean(cycle > 1) - 0.25) < 0.015
    assert z[:, 3:].min() >= 4.0 and z[:, 3:].max() <= 20.0
    # log-uniform: the median mean is the geometric midpoint sqrt(4 x 20) = 8.94, not the arithmetic 12
    assert abs(np.median(z[:, 3]) - np.sqrt(80.0)) < 0.2
    assert p["penalty"].min() >= 2.0 and p["penalty"].max() <= 20.0
    assert abs(np.median(p["penalty"]) - np.sqrt(40.0)) < 0.2
    nb = z[:, 0] == FAMILIES.index("negative_binomial")
    assert np.all(z[~nb, 1] == 0) and z[nb, 1].min() >= 1.0 and z[nb, 1].max() <= 25.0
    np.testing.assert_array_equal(p["holding"], 1.0)
    for row in z[:300]:
        m = model_of(row)  # a valid DemandModel, whose cycle's means are the row's first `cycle` means
        assert m.cycle == int(row[2]) and np.allclose(m.means, row[3:3 + m.cycle])
        np.testing.assert_array_equal(row[3 + m.cycle:], row[2 + m.cycle])  # padded as z_of pads


def test_the_distribution_round_trips_through_json_and_refuses_bad_ranges():
    dist = ProblemDistribution(families=("poisson", "geometric"), lead_times=(1, 8))
    again = ProblemDistribution.of(json.loads(json.dumps(dist.to_dict())))
    assert again == dist
    for bad in ({"mean_range": (5.0, 4.0)}, {"lead_times": (0, 11)}, {"families": ("uniform",)},
                {"penalty_range": (0.0, 3.0)}, {"cycle_probability": 1.5}, {"max_cycle": 1}):
        with pytest.raises(ValueError, match="ProblemDistribution"):
            ProblemDistribution(**bad)
    with pytest.raises(TypeError, match="ProblemDistribution"):
        ProblemDistribution.of([1, 2])


def test_each_env_draws_its_own_problem_at_every_reset_and_the_state_says_L_p_h():
    problems = ProblemDistribution().to_dict()
    env = make_vec("lost_sales", num_envs=256, problems=problems, episode_length=5)
    obs, info = env.reset(seed=3)
    s = obs["state"]
    lead, pen, hold = s[:, -3], s[:, -2], s[:, -1]
    assert len(np.unique(lead)) == 11 and len(np.unique(pen)) == 256 and np.all(hold == 1.0)
    assert len(np.unique(info["z"][:, 3])) == 256
    np.testing.assert_array_equal(lead, env.plant.lead_time)
    first_z = info["z"].copy()
    for _ in range(5):
        obs, _, _, trunc, info = env.step(np.full((256, 1), 10.0))
    assert trunc.all()  # autoreset: the next episode of every env is a new problem
    assert not np.any(np.all(info["z"] == first_z, axis=1))
    assert not np.array_equal(obs["state"][:, -2], pen)
    np.testing.assert_array_equal(obs["state"][:, :-3], 0.0)  # cold start of the new problem


def test_a_drawn_problem_steps_as_the_plant_with_its_L_p_h():
    env = make_vec("lost_sales", num_envs=64, problems=ProblemDistribution().to_dict(),
                   autoreset=False, episode_length=40)
    obs, info = env.reset(seed=5)
    plant = LostSalesBatch(64, env.plant.lead_time.copy(), env.plant.penalty.copy(), env.plant.holding.copy())
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.integers(0, 30, size=64)
        obs, reward, _, _, info = env.step(a[:, None].astype(float))
        out = plant.step(a, info["demand"])
        np.testing.assert_allclose(reward, -out.cost)
        np.testing.assert_array_equal(obs["state"][:, 0], plant.onhand)


def test_a_fixed_z_or_another_z_set_keeps_its_demand_and_still_draws_L_and_p():
    test = get_spec("lost_sales").z_set("test")
    env = make_vec("lost_sales", num_envs=50, z=test[0], problems=ProblemDistribution().to_dict())
    obs, info = env.reset(seed=1)
    np.testing.assert_array_equal(info["z"], np.tile(test[0], (50, 1)))
    assert len(np.unique(obs["state"][:, -2])) == 50
    oracle = make_vec("lost_sales", num_envs=50, z_set="test",
                      problems=ProblemDistribution().to_dict())  # the oracle trains on the test z
    obs, info = oracle.reset(seed=2)
    assert {tuple(r) for r in info["z"]} == {tuple(r) for r in test}
    assert len(np.unique(obs["state"][:, -2])) == 50


def test_the_spec_has_a_train_sample_and_refuses_lead_times_past_the_padding():
    spec = get_spec("lost_sales", problems=ProblemDistribution().to_dict())
    train = spec.z_set("train")
    assert train.shape == (64, spec.z_dim) and "test" in spec.z_sets
    assert "train" not in get_spec("lost_sales").z_sets
    with pytest.raises(ValueError, match="max_lead_time"):
        get_spec("lost_sales", max_lead_time=5, problems=ProblemDistribution().to_dict())


def test_the_base_stock_recorder_gives_the_sales_the_env_shows_under_that_rule():
    from cogol_ros.envs.csmdp import ReplaySource
    from cogol_ros.envs.lost_sales_env import draw, recording_levels

    z = get_spec("lost_sales").z_set("test")
    env_kw = dict(lead_time=3, lost_sales_penalty=10.0, recorder="base_stock")
    seqs = make_vec("lost_sales", num_envs=1, **env_kw).process.sample(z, 80, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    demand = np.stack([draw(z, np.full(2, t), rng) for t in range(79)], axis=1)
    level = recording_levels(z, np.array([3, 3]), np.array([10.0, 10.0]), np.array([1.0, 1.0]))
    assert level.tolist() == [48, 68]  # 40 + 1.335 sd: Poisson sd sqrt(40), geometric sqrt(440)
    env = make_vec("lost_sales", num_envs=2, z=z, autoreset=False, episode_length=79,
                   **{k: v for k, v in env_kw.items() if k != "recorder"})
    obs, _ = env.reset(seed=0, options={"situation_source": ReplaySource(demand[:, :, None])})
    np.testing.assert_array_equal(seqs[:, 0], obs["situation"])
    for t in range(79):
        pos = obs["state"][:, 0] + obs["state"][:, 1:10].sum(-1)
        obs, *_ = env.step(np.maximum(level - pos, 0)[:, None].astype(float))
        np.testing.assert_array_equal(seqs[:, t + 1], obs["situation"])
    assert seqs[:, 1:, 1].mean() > 0.0 and seqs[:, 1:, 0].mean() < demand.mean()  # censored: sales below demand


def test_without_a_recorder_censored_sequences_are_still_refused_and_unknown_recorders_too():
    with pytest.raises(ValueError, match="depend on the orders"):
        make_vec("lost_sales").process.sample(np.array([[0, 0, 1] + [10] * 7]), 5,
                                                                 np.random.default_rng(0))
    with pytest.raises(ValueError, match="recorder"):
        get_spec("lost_sales", recorder="magic")
