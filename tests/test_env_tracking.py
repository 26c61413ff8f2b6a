"""Tracking-1D: spaces, seeding, the situation process against its definition, z sets, and that z matters."""
import gymnasium as gym
import numpy as np
import pytest

import cogol_ros.envs as envs
from cogol_ros.envs.tracking import DT, SPEC, TARGET_NOISE, TargetOnCircle, pd_controller, wrap


def rollout(env, seed, policy, steps):
    obs, info = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(policy(obs, info))
        out.append((obs["state"].copy(), obs["situation"].copy(), np.copy(r)))
    return out


def test_spaces_and_names():
    env = envs.make_vec("tracking", num_envs=4)
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (4, 3) and obs["situation"].shape == (4, 2)
    assert set(obs) == {"state", "situation"}  # z is never observed
    assert info["z"].shape == (4, 1)
    assert env.single_action_space.shape == (1,)
    assert SPEC.state_dim == 3 and SPEC.situation_dim == 2 and SPEC.z_dim == 1
    assert np.allclose(np.linalg.norm(obs["situation"], axis=1), 1.0)


def test_same_seed_same_trajectory_batched_and_single():
    rng_policy = lambda obs, info: np.sin(np.arange(np.size(obs["state"][..., 0])))[:, None] \
        if np.ndim(obs["state"]) == 2 else np.array([0.3])
    a = rollout(envs.make_vec("tracking", num_envs=3), 7, rng_policy, 50)
    b = rollout(envs.make_vec("tracking", num_envs=3), 7, rng_policy, 50)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    s1 = rollout(envs.make("tracking"), 3, rng_policy, 30)
    s2 = rollout(envs.make("tracking"), 3, rng_policy, 30)
    for x, y in zip(s1, s2):
        np.testing.assert_array_equal(x[0], y[0])
    c = rollout(envs.make_vec("tracking", num_envs=3), 8, rng_policy, 5)
    assert not np.array_equal(a[4][1], c[4][1])


def test_single_env_is_batch_of_one():
    single, batch = envs.make("tracking", z=[1.0]), envs.make_vec("tracking", num_envs=1, z=[1.0], autoreset=False)
    o1, _ = single.reset(seed=5)
    o2, _ = batch.reset(seed=5)
    for _ in range(20):
        o1, r1, *_ = single.step(np.array([0.5]))
        o2, r2, *_ = batch.step(np.array([[0.5]]))
        np.testing.assert_array_equal(o1["state"], o2["state"][0])
        assert r1 == r2[0]


def test_situation_process_matches_definition():
    proc = TargetOnCircle()
    rng = np.random.default_rng(0)
    n = 20000
    z = np.full((n, 1), 2.0)
    c0 = proc.initial(z, rng)
    c1 = proc.step(c0, z, rng)
    dtheta = wrap(proc.angle(c1) - proc.angle(c0))
    assert abs(dtheta.mean() - 2.0 * DT) < 4 * TARGET_NOISE * np.sqrt(DT) / np.sqrt(n)
    assert dtheta.std() == pytest.approx(TARGET_NOISE * np.sqrt(DT), rel=0.03)
    assert np.allclose(np.linalg.norm(c1, axis=1), 1.0)


def test_z_sets_have_gap_and_extrapolation():
    train, test = SPEC.z_set("train")[:, 0], SPEC.z_set("test")[:, 0]
    assert not set(train) & set(test)
    interp = SPEC.z_set("test_interp")[:, 0]
    extrap = SPEC.z_set("test_extrap")[:, 0]
    assert np.all((interp > train.min()) & (interp < train.max()))
    assert np.all((extrap > train.max()) | (extrap < train.min()))
    env = envs.make_vec("tracking", num_envs=64, z_set="test")
    _, info = env.reset(seed=1)
    assert set(info["z"][:, 0]) <= set(test)


def test_controller_told_z_beats_controller_seeing_only_c():
    """z matters: the same PD controller with the true target speed as feed-forward wins on every seed."""
    for z in SPEC.z_set("test")[:, 0]:
        returns = {}
        for told in (True, False):
            env = envs.make_vec("tracking", num_envs=8, z=[z], autoreset=False)
            obs, info = env.reset(seed=11)
            total = np.zeros(8)
            for _ in range(SPEC.episode_length):
                z_hat = info["z"][:, 0] if told else np.zeros(8)
                obs, r, term, trunc, info = env.step(pd_controller(obs["state"], obs["situation"], z_hat))
                total += r
            assert trunc.all() and not term.any()
            returns[told] = total
        assert np.all(returns[True] > returns[False]), (z, returns)
        assert returns[True].mean() - returns[False].mean() > 50.0


def test_autoreset_and_truncation():
    env = envs.make_vec("tracking", num_envs=2, episode_length=5)
    env.reset(seed=0)
    for t in range(5):
        obs, r, term, trunc, info = env.step(np.zeros((2, 1)))
    assert trunc.all() and "final_obs" in info and np.all(info["t"] == 0)
    env = envs.make_vec("tracking", num_envs=1, episode_length=3, autoreset=False)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros((1, 1)))
    with pytest.raises(RuntimeError):
        env.step(np.zeros((1, 1)))


@pytest.mark.parametrize("bad", [np.array([[np.nan]]), np.array([[1.0, 2.0]]), np.array([]), np.array([[np.inf]])])
def test_bad_action_rejected(bad):
    env = envs.make_vec("tracking", num_envs=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


def test_external_situation_and_bad_situation():
    env = envs.make_vec("tracking", num_envs=1, autoreset=False)
    fed = [np.array([0.0, 1.0]), np.array([np.nan, 1.0])]
    env.reset(seed=0, options={"situation": [[1.0, 0.0]], "situation_source": envs.FeedSource(lambda: fed.pop(0))})
    obs, *_ = env.step(np.zeros((1, 1)))
    np.testing.assert_array_equal(obs["situation"], [[0.0, 1.0]])
    with pytest.raises(ValueError, match="situation"):
        env.step(np.zeros((1, 1)))
    with pytest.raises(RuntimeError, match="feed"):
        envs.FeedSource(lambda: None).situations(np.arange(1), np.zeros(1, dtype=int))
    with pytest.raises(TypeError, match="SituationSource"):
        env.reset(options={"situation_source": [[0.0, 1.0]]})
    with pytest.raises(ValueError, match="z"):
        envs.make_vec("tracking", num_envs=2, z=[[1.0], [np.nan]])


def test_replayed_situations_reach_the_env_through_gym_make_wrappers():
    """A source given as a reset option drives c_t through every wrapper gym.make adds (and more)."""
    seq = TargetOnCircle().sample(np.array([[3.0]]), 5, np.random.default_rng(11))[0]
    env = gym.wrappers.RecordEpisodeStatistics(gym.make("cogol/Tracking1D-v0", z=[3.0], episode_length=7))
    obs, _ = env.reset(seed=0, options={"situation_source": envs.ReplaySource(seq, end="wrap")})
    seen = [obs["situation"]]
    for _ in range(7):
        obs, r, term, trunc, info = env.step(np.zeros(1))
        seen.append(obs["situation"])
    np.testing.assert_array_equal(np.array(seen), seq[np.arange(8) % 5])
    assert trunc and not term and "episode" in info
    # The source stays for later episodes until a reset replaces it; None restores the env's process.
    obs, _ = env.reset(seed=1)
    np.testing.assert_array_equal(obs["situation"], seq[0])
    obs, _ = env.reset(seed=1, options={"situation_source": None})
    assert not np.array_equal(obs["situation"], seq[0])
    obs2, *_ = env.step(np.zeros(1))
    ref = gym.make("cogol/Tracking1D-v0", z=[3.0])
    ref_obs, _ = ref.reset(seed=1)
    np.testing.assert_array_equal(ref_obs["situation"], obs["situation"])
    np.testing.assert_array_equal(ref.step(np.zeros(1))[0]["situation"], obs2["situation"])


def test_a_source_gives_the_same_episode_as_the_process_it_replays():
    """Replaying the process's own situations reproduces the internal episode exactly (rewards and
    states): a source takes nothing from the env's generator."""
    z = np.array([[2.0], [1.0]])
    ref = envs.make_vec("tracking", num_envs=2, z=z, autoreset=False, episode_length=30)
    obs, _ = ref.reset(seed=3)
    cs, rs, ss = [obs["situation"]], [], [obs["state"]]
    for t in range(30):
        obs, r, *_ = ref.step(np.full((2, 1), np.sin(t)))
        cs.append(obs["situation"]), rs.append(r), ss.append(obs["state"])
    # the internal process draws c_1 from the env's generator, so the replayed run draws it too:
    # reset with the same seed first, then hand the recorded sequence in for c_2.. (the feed path of the sim)
    env = envs.make_vec("tracking", num_envs=2, z=z, autoreset=False, episode_length=30)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs["situation"], cs[0])
    env.set_situation_source(envs.ReplaySource(np.stack(cs, axis=1), end="hold"))
    for t in range(30):
        obs, r, *_ = env.step(np.full((2, 1), np.sin(t)))
        np.testing.assert_array_equal(obs["situation"], cs[t + 1])
        np.testing.assert_array_equal(obs["state"], ss[t + 1])
        np.testing.assert_array_equal(r, rs[t])


def test_gymnasium_registration():
    env = gym.make("cogol/Tracking1D-v0", z=[2.0])
    obs, info = env.reset(seed=0)
    assert info["z"][0] == 2.0 and obs["state"].shape == (3,)
    vec = gym.make_vec("cogol/Tracking1D-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = vec.reset(seed=0)
    assert obs["situation"].shape == (3, 2)
