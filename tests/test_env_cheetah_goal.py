"""Cheetah-Goal: spaces, determinism, the goal process against its definition, reward, time limits."""
from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import cogol_ros.envs  # noqa: F401  (registers the gymnasium ids)
from cogol_ros.envs import FeedSource, ReplaySource
from cogol_ros.envs.cheetah_goal import (DT, SPEC, XML_PATH, CheetahGoalConfig, CheetahGoalEnv, CheetahGoalVec,
                                         GoalJumpProcess, load_model)

pytestmark = pytest.mark.timeout(60)


def _rollout(env, steps: int, seed: int):
    """States, situations and rewards of `steps` uniform random actions from reset(seed)."""
    rng = np.random.default_rng(seed + 1)
    obs, _ = env.reset(seed=seed)
    states, goals, rewards = [obs["state"]], [obs["situation"]], []
    for _ in range(steps):
        obs, r, *_ = env.step(rng.uniform(-1, 1, env.action_space.shape))
        states.append(obs["state"]), goals.append(obs["situation"]), rewards.append(r)
    return np.array(states), np.array(goals), np.array(rewards)


def test_spec_names_come_from_the_halfcheetah_model():
    model = mujoco.MjModel.from_xml_path(str(XML_PATH))
    joints = [model.joint(i).name for i in range(model.njnt)]
    assert XML_PATH.parts[-4:] == ("envs", "mujoco", "assets", "half_cheetah.xml")
    assert SPEC.state_names == tuple(joints) + tuple(f"{j}_vel" for j in joints)
    assert SPEC.state_names[:3] == ("rootx", "rootz", "rooty") and SPEC.state_dim == 18
    assert SPEC.action_names == ("bthigh", "bshin", "bfoot", "fthigh", "fshin", "ffoot")
    assert SPEC.situation_names == ("goal_x",) and SPEC.z_dim == 2
    assert SPEC.action_low == (-1.0,) * 6 and SPEC.action_high == (1.0,) * 6
    assert DT == pytest.approx(0.05) and SPEC.dt == DT and SPEC.episode_length == 200


def test_load_model_writes_no_log_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    handler = mujoco.get_mju_user_warning()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_model()
    assert model.nu == 6 and not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert all("MuJoCo (half_cheetah.xml)" in str(w.message) for w in caught)
    assert mujoco.get_mju_user_warning() is handler  # the global handler is restored


def test_spaces():
    env = CheetahGoalVec(num_envs=3)
    assert env.single_observation_space["state"].shape == (18,)
    assert env.single_observation_space["situation"].shape == (1,)
    assert env.observation_space["state"].shape == (3, 18)
    assert env.action_space.shape == (3, 6)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    single = CheetahGoalEnv()
    obs, _ = single.reset(seed=0)
    assert single.observation_space.contains(obs) and single.action_space.shape == (6,)


def test_z_sets_train_decreasing_test_increasing():
    train, test = SPEC.z_set("train"), SPEC.z_set("test")
    assert len(train) >= 3 and len(test) >= 3
    assert np.all(train[:, 0] < 0) and np.all(test[:, 0] > 0)
    for z in (train, test):
        assert np.all((z[:, 1] > 0) & (z[:, 1] < 1))
        assert np.all((np.abs(z[:, 0]) >= 0.5) & (np.abs(z[:, 0]) <= 2.0))
        assert np.all((1 / z[:, 1] >= 20) & (1 / z[:, 1] <= 50))  # mean segment length in steps
    goals = GoalJumpProcess().sample(np.repeat(train, 50, axis=0), 200, np.random.default_rng(0))
    assert np.all(np.diff(goals[..., 0], axis=1) <= 0)
    goals = GoalJumpProcess().sample(np.repeat(test, 50, axis=0), 200, np.random.default_rng(0))
    assert np.all(np.diff(goals[..., 0], axis=1) >= 0)


def test_reset_noise_like_halfcheetah_v5():
    env = CheetahGoalVec(num_envs=200)
    obs, info = env.reset(seed=3)
    qpos, qvel = obs["state"][:, :9], obs["state"][:, 9:]
    assert np.all(np.abs(qpos) <= 0.1) and qpos.std() == pytest.approx(0.1 / np.sqrt(3), rel=0.1)
    assert qvel.std() == pytest.approx(0.1, rel=0.1) and abs(qvel.mean()) < 0.02
    assert np.all(np.abs(obs["situation"]) <= 0.1) and np.all(info["t"] == 0)


def test_same_seed_same_trajectory_batched_and_single():
    a, b = _rollout(CheetahGoalVec(num_envs=2), 30, seed=7), _rollout(CheetahGoalVec(num_envs=2), 30, seed=7)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _rollout(CheetahGoalVec(num_envs=2), 30, seed=8)
    assert not np.array_equal(a[0], c[0])
    assert not np.allclose(a[0][-1, :, :9], a[0][0, :, :9])  # the actions move the cheetah
    s1, s2 = _rollout(CheetahGoalEnv(), 30, seed=7), _rollout(CheetahGoalEnv(), 30, seed=7)
    for x, y in zip(s1, s2):
        np.testing.assert_array_equal(x, y)


def test_reward_is_distance_plus_control_cost():
    env = CheetahGoalVec(num_envs=3, config=CheetahGoalConfig(ctrl_cost_weight=0.25))
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-1, 1, (3, 6))
        distance = np.abs(obs["state"][:, 0] - obs["situation"][:, 0])
        obs, r, terminated, _, info = env.step(a)
        np.testing.assert_allclose(info["distance"], distance)
        np.testing.assert_allclose(info["ctrl_cost"], 0.25 * np.sum(a ** 2, axis=1))
        np.testing.assert_allclose(r, -distance - 0.25 * np.sum(a ** 2, axis=1))
        assert not terminated.any()


def test_z_in_info_never_in_obs():
    z = np.array([-1.0, 0.03])
    env = CheetahGoalVec(num_envs=2, z=z)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"state", "situation"}
    np.testing.assert_array_equal(info["z"], np.tile(z, (2, 1)))
    _, _, _, _, info = env.step(np.zeros((2, 6)))
    np.testing.assert_array_equal(info["z"], np.tile(z, (2, 1)))
    for o in (obs["state"], obs["situation"]):
        assert not np.any(np.isin(o, z))
    single = CheetahGoalEnv(z_set="test")
    obs, info = single.reset(seed=0)
    assert set(obs) == {"state", "situation"}
    assert any(np.array_equal(info["z"], t) for t in SPEC.z_set("test"))


@pytest.mark.parametrize("z", [(-1.0, 0.03), (2.0, 0.2)])
def test_goal_process_matches_its_definition(z):
    delta, h = z
    n, length = 2000, 200
    goals = GoalJumpProcess().sample(np.tile(z, (n, 1)), length, np.random.default_rng(0))[..., 0]
    assert np.all(np.abs(goals[:, 0]) <= 0.1)
    steps = np.diff(goals, axis=1)
    jumped = steps != 0
    # piecewise constant, and every jump is exactly delta
    np.testing.assert_allclose(steps[jumped], delta, atol=1e-9)
    rate, count = jumped.mean(), jumped.size
    assert abs(rate - h) < 5 * np.sqrt(h * (1 - h) / count)
    # memoryless (geometric segments): a jump is as likely right after a jump as anywhere
    after = jumped[:, 1:][jumped[:, :-1]]
    assert abs(after.mean() - h) < 5 * np.sqrt(h * (1 - h) / after.size)


def test_goal_process_jump_noise():
    delta, h, sigma = -1.0, 0.3, 0.2
    goals = GoalJumpProcess(jump_noise=sigma).sample(np.tile((delta, h), (500, 1)), 100,
                                                     np.random.default_rng(1))[..., 0]
    steps = np.diff(goals, axis=1)
    sizes = steps[steps != 0]
    assert abs(sizes.mean() - delta) < 5 * sigma / np.sqrt(sizes.size)
    assert sizes.std() == pytest.approx(sigma, rel=0.05)


def test_goal_process_rejects_bad_patterns():
    proc, rng = GoalJumpProcess(), np.random.default_rng(0)
    with pytest.raises(ValueError, match="jump_prob"):
        proc.initial(np.array([[-1.0, 1.5]]), rng)
    with pytest.raises(ValueError, match="shape"):
        proc.step(np.zeros((1, 1)), np.array([-1.0, 0.1, 0.0]), rng)
    with pytest.raises(ValueError, match="jump_prob"):
        CheetahGoalVec(num_envs=1, z=(-1.0, -0.1)).reset(seed=0)
    with pytest.raises(ValueError, match="ctrl_cost_weight"):
        CheetahGoalConfig(ctrl_cost_weight=-1.0)


def test_autoreset_truncates_at_200_with_final_obs():
    env = CheetahGoalVec(num_envs=2)
    env.reset(seed=0)
    for t in range(1, 201):
        obs, _, terminated, truncated, info = env.step(np.zeros((2, 6)))
        assert not terminated.any()
        if t < 200:
            assert not truncated.any() and "final_obs" not in info
    assert truncated.all() and info["_final_obs"].all()
    assert info["final_obs"]["state"].shape == (2, 18)
    assert not np.array_equal(info["final_obs"]["state"], obs["state"])
    assert np.all(np.abs(obs["state"][:, :9]) <= 0.1) and np.all(np.abs(obs["situation"]) <= 0.1)
    _, _, _, truncated, info = env.step(np.zeros((2, 6)))
    assert not truncated.any() and np.all(info["t"] == 1)


def test_single_env_truncates_and_requires_reset():
    env = CheetahGoalEnv()
    env.reset(seed=0)
    for _ in range(200):
        _, r, terminated, truncated, _ = env.step(np.zeros(6))
        assert isinstance(r, float) and not terminated
    assert truncated
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6))


@pytest.mark.parametrize("action", [np.full(6, np.nan), np.zeros(5), np.zeros((2, 6)), [np.inf] + [0.0] * 5])
def test_rejects_bad_actions(action):
    env = CheetahGoalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_gymnasium_make_and_make_vec():
    env = gym.make("cogol/CheetahGoal-v0")
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (18,) and "z" in info
    obs, r, terminated, truncated, info = env.step(env.action_space.sample())
    assert np.isfinite(r) and not terminated and not truncated and "distance" in info
    env.close()
    vec = gym.make_vec("cogol/CheetahGoal-v0", num_envs=3, vectorization_mode="vector_entry_point", z_set="test")
    assert isinstance(vec.unwrapped, CheetahGoalVec) and vec.num_envs == 3
    obs, info = vec.reset(seed=0)
    assert obs["state"].shape == (3, 18) and np.all(info["z"][:, 0] > 0)
    obs, r, *_ = vec.step(np.zeros((3, 6)))
    assert r.shape == (3,)
    vec.close()


def test_external_situation_feed():
    env = CheetahGoalVec(num_envs=2)
    obs, _ = env.reset(seed=0, options={"situation": [[1.0], [-2.0]]})
    np.testing.assert_array_equal(obs["situation"], [[1.0], [-2.0]])
    fed = [np.array([[3.0], [4.0]]), np.array([[3.0], [4.0]]), [[np.nan], [0.0]]]
    env.set_situation_source(FeedSource(lambda: fed.pop(0)))
    obs, _, _, _, info = env.step(np.zeros((2, 6)))
    np.testing.assert_array_equal(obs["situation"], [[3.0], [4.0]])
    _, _, _, _, info = env.step(np.zeros((2, 6)))
    np.testing.assert_allclose(info["distance"], np.abs(obs["state"][:, 0] - [3.0, 4.0]))
    with pytest.raises(ValueError, match="situation"):
        env.step(np.zeros((2, 6)))
    single = CheetahGoalEnv()
    obs, _ = single.reset(seed=0, options={"situation_source": ReplaySource([[1.0], [5.0]])})
    np.testing.assert_array_equal(obs["situation"], [1.0])
    obs, *_ = single.step(np.zeros(6))
    np.testing.assert_array_equal(obs["situation"], [5.0])
