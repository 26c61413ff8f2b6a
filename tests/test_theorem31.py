"""Theorem 3.1 on finite CS-MDPs: off-dynamics Q-learning (eq. 5) converges to the test Q* when the
training environments cover what the test MDP needs, and provably does not when they do not."""
import numpy as np
import pytest

from cogol_ros.theory import (
    FiniteCSMDP,
    QLearningConfig,
    SituationChain,
    bellman_backup,
    covered,
    joint_transition,
    off_dynamics_q_learning,
    random_csmdp,
    reachable_pairs,
    shift_chain,
    uncovered,
    value_iteration,
)

N_S, N_A, N_C, GAMMA = 3, 2, 4, 0.9
CONFIG = QLearningConfig(iterations=2000, num_envs=64)


@pytest.fixture(scope="module")
def mdp() -> FiniteCSMDP:
    """3 states, 2 actions, 4 situations; situation 3 carries a bonus, so where c goes next matters."""
    base = random_csmdp(N_S, N_A, N_C, np.random.default_rng(0), gamma=GAMMA)
    reward = base.R.copy()
    reward[:, :, 3] += 2.0
    return FiniteCSMDP(P_s=base.P_s, R=reward, gamma=GAMMA)


def _rel_err(q: np.ndarray, q_star: np.ndarray, mask: np.ndarray | None = None) -> float:
    diff = np.abs(q - q_star) if mask is None else np.abs(q - q_star)[mask]
    return float(diff.max() / np.abs(q_star).max())


# -- (1) covered: relabelled Q-learning finds the test Q*; plain Q-learning finds the training one ----
def test_covered_shift_converges_to_test_q_star(mdp):
    down, up = shift_chain(N_C, -1, 0.9), shift_chain(N_C, +1, 0.9)
    assert covered([down], up) and covered([down], up, mdp=mdp)
    q_test, q_train = value_iteration(mdp, up), value_iteration(mdp, down)
    assert _rel_err(q_train, q_test) > 0.12          # the shift is large enough to tell the two apart

    res = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(1), CONFIG)
    assert res.relevant.all() and (res.counts > 0).all()
    np.testing.assert_allclose(res.q_star, q_test)
    assert _rel_err(res.q, q_test) < 0.02
    assert res.max_error[-1] < 0.2 * res.max_error[0]
    assert res.tuples[-1] == CONFIG.iterations * CONFIG.num_envs and len(res.tuples) == len(res.max_error)

    plain = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(1),
                                    QLearningConfig(iterations=2000, num_envs=64, relabel=False))
    assert _rel_err(plain.q, q_train) < 0.03         # converges, but to the training MDP's Q*
    assert _rel_err(plain.q, q_test) > 0.1


def test_several_training_chains_and_epsilon_greedy(mdp):
    """Which environment a tuple comes from only changes how often entries are updated."""
    trains = [shift_chain(N_C, -1, 0.9), shift_chain(N_C, 0, 0.0)]   # moving down, standing still
    up = shift_chain(N_C, +1, 0.9)
    res = off_dynamics_q_learning(mdp, trains, up, np.random.default_rng(2),
                                  QLearningConfig(iterations=2000, num_envs=64, epsilon=0.3))
    assert _rel_err(res.q, value_iteration(mdp, up)) < 0.05


# -- (2) not covered: a situation the test chain moves through is never visited in training ---------
def test_uncovered_situation_is_never_updated(mdp):
    support = [0, 1, 2]                               # training never leaves {0, 1, 2}
    trains = [shift_chain(N_C, -1, 0.9, support=support), shift_chain(N_C, +1, 0.9, support=support)]
    up = shift_chain(N_C, +1, 0.9)                    # the test chain moves 2 -> 3 -> 0
    assert not covered(trains, up) and not covered(trains, up, mdp=mdp)
    np.testing.assert_array_equal(uncovered(trains, up), [False, False, False, True])
    np.testing.assert_array_equal(uncovered(trains, up, mdp=mdp)[:, 3], True)

    res = off_dynamics_q_learning(mdp, trains, up, np.random.default_rng(3), CONFIG)
    assert (res.counts[:, 3] == 0).all()
    np.testing.assert_array_equal(res.q[:, 3], CONFIG.q_init)      # never updated, exactly
    floor = np.abs(res.q_star[:, 3] - CONFIG.q_init).min()
    assert (res.max_error >= floor).all() and floor > 0.5 * np.abs(res.q_star).max()
    # covered situation 2 bootstraps from the stale entries of 3, so it is wrong as well
    assert _rel_err(res.q[:, 2], res.q_star[:, 2]) > 0.1


def test_pair_coverage_is_stricter_than_situation_coverage():
    """Every situation visited in training, yet a pair (s, c) the test needs is not: s' = c here."""
    p_s = np.zeros((2, 1, 2, 2))
    p_s[:, :, 0, 0] = p_s[:, :, 1, 1] = 1.0
    mdp = FiniteCSMDP(P_s=p_s, R=np.ones((2, 1, 2)), gamma=0.5, mu_s=[1.0, 0.0])
    stay = SituationChain(P=np.eye(2))
    switch = SituationChain(P=[[0.0, 1.0], [1.0, 0.0]])
    assert covered([stay], switch) and not covered([stay], switch, mdp=mdp)
    np.testing.assert_array_equal(uncovered([stay], switch, mdp=mdp), [[False, False], [True, False]])
    np.testing.assert_array_equal(reachable_pairs(mdp, stay), [[True, True], [False, True]])

    res = off_dynamics_q_learning(mdp, [stay], switch, np.random.default_rng(4),
                                  QLearningConfig(iterations=200, num_envs=16))
    assert res.counts[1, 0, 0] == 0 and res.q[1, 0, 0] == 0.0 and res.q_star[1, 0, 0] == pytest.approx(2.0)


def test_situation_coverage_matches_pair_coverage_for_dense_state_transitions():
    """The docstring's claim: with P_s > 0 and a full-support mu_s the two conditions agree."""
    rng = np.random.default_rng(5)
    mdp = random_csmdp(3, 2, 5, rng)
    outcomes = set()
    for _ in range(40):
        chains = []
        for _ in range(3):
            p = rng.random((5, 5)) * (rng.random((5, 5)) < 0.3) + np.eye(5) * 1e-3
            init = rng.random(5) * (rng.random(5) < 0.4)
            init[rng.integers(5)] += 1.0
            chains.append(SituationChain(P=p / p.sum(1, keepdims=True), init=init / init.sum()))
        result = covered(chains[:2], chains[2])
        assert result == covered(chains[:2], chains[2], mdp=mdp)
        outcomes.add(result)
    assert outcomes == {True, False}


# -- (3) exact dynamic programming ---------------------------------------------------------------
def test_value_iteration_satisfies_bellman_optimality(mdp):
    chain = shift_chain(N_C, +1, 0.7)
    q = value_iteration(mdp, chain, tol=1e-10)
    t = joint_transition(mdp, chain)
    assert t.shape == (N_S * N_C, N_A, N_S * N_C)
    np.testing.assert_allclose(t.sum(-1), 1.0)
    r_flat = np.transpose(mdp.R, (0, 2, 1)).reshape(N_S * N_C, N_A)
    q_flat = q.reshape(N_S * N_C, N_A)
    np.testing.assert_allclose(r_flat + GAMMA * t @ q_flat.max(1), q_flat, atol=1e-9)
    np.testing.assert_allclose(bellman_backup(mdp, chain, q), q, atol=1e-9)
    # the greedy policy's exact value (linear solve) is Q*
    pi = q_flat.argmax(1)
    p_pi = t[np.arange(N_S * N_C), pi]
    v_pi = np.linalg.solve(np.eye(N_S * N_C) - GAMMA * p_pi, r_flat[np.arange(N_S * N_C), pi])
    np.testing.assert_allclose(r_flat + GAMMA * t @ v_pi, q_flat, atol=1e-8)


# -- determinism and input checks ------------------------------------------------------------------
def test_same_seed_same_result(mdp):
    down, up = shift_chain(N_C, -1, 0.9), shift_chain(N_C, +1, 0.9)
    cfg = QLearningConfig(iterations=50, num_envs=16, epsilon=0.5)
    a = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(7), cfg)
    b = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(7), cfg)
    c = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(8), cfg)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.max_error, b.max_error)
    assert not np.array_equal(a.q, c.q)


@pytest.mark.parametrize("build, match", [
    (lambda: FiniteCSMDP(P_s=np.full((2, 1, 2, 2), 0.4), R=np.zeros((2, 1, 2)), gamma=0.9), "sum to 1"),
    (lambda: FiniteCSMDP(P_s=np.full((2, 1, 2, 2), 0.5), R=np.zeros((2, 2)), gamma=0.9), "R must"),
    (lambda: FiniteCSMDP(P_s=np.full((2, 1, 2, 2), 0.5), R=np.zeros((2, 1, 2)), gamma=1.0), "gamma"),
    (lambda: SituationChain(P=[[0.5, 0.5]]), "square"),
    (lambda: SituationChain(P=np.eye(2), init=[1.5, -0.5]), "non-negative"),
    (lambda: shift_chain(3, 1, 0.5, support=[0, 3]), "support"),
    (lambda: QLearningConfig(epsilon=0.0), "epsilon"),
    (lambda: QLearningConfig(lr_omega=0.5), "lr_omega"),
])
def test_bad_input_raises(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_mismatched_chain_raises(mdp):
    with pytest.raises(ValueError, match="situations"):
        off_dynamics_q_learning(mdp, [shift_chain(3, 1, 0.5)], shift_chain(N_C, 1, 0.5), np.random.default_rng(0))
    with pytest.raises(ValueError, match="at least one"):
        covered([], shift_chain(N_C, 1, 0.5))
