"""Theorem 3.1 on finite CS-MDPs. The paper's coverage condition (`transition_coverage`: every test
transition (c, c') has positive probability in some training matrix) checked as written, and the
condition off-dynamics Q-learning (eq. 5) actually needs (`visitation_coverage`: every situation, or
pair (s, c), the test MDP can reach is visited in training). The paper's condition is neither
necessary nor sufficient (two counterexamples below); the visitation condition is both. Relabelling
from a test chain estimated from offline sequences converges to that estimate's Q*."""
import json

import numpy as np
import pytest

from lab.reproduce import TheoryExperiment, run_theory
from cogol_ros.theory import (
    FiniteCSMDP,
    QLearningConfig,
    SituationChain,
    bellman_backup,
    coverage_cases,
    estimate_chain,
    example_csmdp,
    joint_transition,
    off_dynamics_q_learning,
    random_csmdp,
    reachable_pairs,
    relative_error,
    sample_situations,
    shift_chain,
    transition_coverage,
    uncovered_transitions,
    unvisited,
    value_iteration,
    visitation_coverage,
)

N_S, N_A, N_C, GAMMA = 3, 2, 4, 0.9
CONFIG = QLearningConfig(iterations=2000, num_envs=64)


@pytest.fixture(scope="module")
def mdp() -> FiniteCSMDP:
    """3 states, 2 actions, 4 situations; situation 3 carries a bonus, so where c goes next matters."""
    m = example_csmdp(seed=0, gamma=GAMMA)
    base = random_csmdp(N_S, N_A, N_C, np.random.default_rng(0), gamma=GAMMA)
    np.testing.assert_array_equal(m.P_s, base.P_s)
    np.testing.assert_array_equal(m.R[:, :, 3], base.R[:, :, 3] + 2.0)
    np.testing.assert_array_equal(m.R[:, :, :3], base.R[:, :, :3])
    return m


_rel_err = relative_error


# -- (0) the two conditions on hand-made matrices ---------------------------------------------------
def test_transition_coverage_as_the_paper_writes_it():
    """Every (c, c') with p_test > 0 needs p_train > 0 in some training matrix; zeros of the test matrix
    ask nothing; the union over training matrices counts; initial distributions play no part."""
    test = np.array([[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [1.0, 0.0, 0.0]])
    same_support = np.array([[0.9, 0.1, 0.0], [0.0, 0.1, 0.9], [1.0, 0.0, 0.0]])
    assert transition_coverage([same_support], test)
    dense = np.full((3, 3), 1 / 3)
    assert transition_coverage([dense], test)                      # extra training transitions are fine
    missing = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.5], [1.0, 0.0, 0.0]])   # no 0 -> 1
    assert not transition_coverage([missing], test)
    np.testing.assert_array_equal(np.argwhere(uncovered_transitions([missing], test)), [[0, 1]])
    only_01 = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    assert transition_coverage([missing, only_01], test)           # union of the training matrices
    np.testing.assert_array_equal(np.argwhere(uncovered_transitions([only_01], test)), [[0, 0], [1, 2], [2, 0]])
    # chains and matrices agree, whatever the initial distributions
    assert transition_coverage([SituationChain(P=missing, init=[0, 0, 1.0]), SituationChain(P=only_01, init=[1.0, 0, 0])],
                               SituationChain(P=test, init=[0, 1.0, 0]))
    with pytest.raises(ValueError, match="same size"):
        transition_coverage([np.eye(2)], test)
    with pytest.raises(ValueError, match="at least one"):
        transition_coverage([], test)


def test_visitation_coverage_on_hand_made_chains():
    """Every situation the test chain can reach (from its init) must be reached by some training chain
    (from its init); transitions do not matter."""
    test = SituationChain(P=[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], init=[1.0, 0, 0])   # 0 -> 1 -> 2 -> 0
    stay = SituationChain(P=np.eye(3))                              # uniform init: visits all, moves never
    assert visitation_coverage([stay], test) and not transition_coverage([stay], test)
    stay_0 = SituationChain(P=np.eye(3), init=[1.0, 0, 0])
    assert not visitation_coverage([stay_0], test)
    np.testing.assert_array_equal(unvisited([stay_0], test), [False, True, True])
    assert visitation_coverage([stay_0, SituationChain(P=np.eye(3), init=[0, 0.5, 0.5])], test)
    # the test chain's own init decides what it needs: started in 2 and absorbing, it needs only 2
    absorbing_2 = SituationChain(P=[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]], init=[0, 0, 1.0])
    assert visitation_coverage([SituationChain(P=np.eye(3), init=[0, 0, 1.0])], absorbing_2)
    # reached through the training chain's own moves, not its init
    walk = SituationChain(P=[[0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]], init=[1.0, 0, 0])
    assert visitation_coverage([walk], test)


# -- (1) the paper's condition is not necessary: violated, every situation visited, small error -------
def test_visitation_without_transition_coverage_converges_to_test_q_star(mdp):
    """The headline case: training moves down, test up. The paper's condition fails (no training
    matrix has c -> c+1) but every situation is visited, and relabelled Q-learning finds the test Q*;
    plain Q-learning finds the training one."""
    down, up = shift_chain(N_C, -1, 0.9), shift_chain(N_C, +1, 0.9)
    assert not transition_coverage([down], up)
    np.testing.assert_array_equal(np.argwhere(uncovered_transitions([down], up)), [[0, 1], [1, 2], [2, 3], [3, 0]])
    assert visitation_coverage([down], up) and visitation_coverage([down], up, mdp=mdp)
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


# -- (2) the paper's condition is not sufficient: holds, one situation never visited, large error -----
def test_transition_coverage_without_visitation_does_not_converge(mdp):
    """Two training chains hold every test transition between them (A: 0 -> 1 -> 2 -> 0 and, in its
    never-reached row 3, 3 -> 0; B: 0 <-> 1 and, in its never-reached row 2, 2 -> 3), yet neither visits
    3. Q(., 3) is never updated, and the error stays at the size of Q* itself."""
    case = coverage_cases()["transitions-held-never-visited"]
    trains, up = list(case.train), case.test
    np.testing.assert_array_equal(up.P, shift_chain(N_C, +1, 0.9).P)
    assert transition_coverage(trains, up)
    assert not visitation_coverage(trains, up) and not visitation_coverage(trains, up, mdp=mdp)
    np.testing.assert_array_equal(unvisited(trains, up), [False, False, False, True])

    res = off_dynamics_q_learning(mdp, trains, up, np.random.default_rng(3), CONFIG)
    assert (res.counts[:, 3] == 0).all() and (res.counts[:, :3] > 0).all()
    np.testing.assert_array_equal(res.q[:, 3], CONFIG.q_init)
    assert _rel_err(res.q, res.q_star, res.relevant) > 0.5
    assert _rel_err(res.q[:, 2], res.q_star[:, 2]) > 0.1           # 2 bootstraps from the stale 3


def test_the_four_cases_agree_with_visitation_not_transitions(mdp):
    """Over all four combinations, the error is small exactly when visitation coverage holds."""
    cases = coverage_cases()
    assert [(transition_coverage(c.train, c.test), visitation_coverage(c.train, c.test)) for c in cases.values()] == \
        [(True, True), (False, True), (True, False), (False, False)]
    for i, case in enumerate(cases.values()):
        res = off_dynamics_q_learning(mdp, list(case.train), case.test, np.random.default_rng(10 + i), CONFIG)
        err = _rel_err(res.q, res.q_star, res.relevant)
        assert (err < 0.03) if visitation_coverage(case.train, case.test, mdp=mdp) else (err > 0.5), (case.name, err)


# -- (3) neither holds: a situation the test chain moves through is never visited in training --------
def test_unvisited_situation_is_never_updated(mdp):
    support = [0, 1, 2]                               # training never leaves {0, 1, 2}
    trains = [shift_chain(N_C, -1, 0.9, support=support), shift_chain(N_C, +1, 0.9, support=support)]
    up = shift_chain(N_C, +1, 0.9)                    # the test chain moves 2 -> 3 -> 0
    assert not visitation_coverage(trains, up) and not visitation_coverage(trains, up, mdp=mdp)
    assert not transition_coverage(trains, up)
    np.testing.assert_array_equal(np.argwhere(uncovered_transitions(trains, up)), [[2, 3], [3, 0]])
    np.testing.assert_array_equal(unvisited(trains, up), [False, False, False, True])
    np.testing.assert_array_equal(unvisited(trains, up, mdp=mdp)[:, 3], True)

    res = off_dynamics_q_learning(mdp, trains, up, np.random.default_rng(3), CONFIG)
    assert (res.counts[:, 3] == 0).all()
    np.testing.assert_array_equal(res.q[:, 3], CONFIG.q_init)      # never updated, exactly
    floor = np.abs(res.q_star[:, 3] - CONFIG.q_init).min()
    assert (res.max_error >= floor).all() and floor > 0.5 * np.abs(res.q_star).max()
    # covered situation 2 bootstraps from the stale entries of 3, so it is wrong as well
    assert _rel_err(res.q[:, 2], res.q_star[:, 2]) > 0.1


def test_pair_visitation_is_stricter_than_situation_visitation():
    """Every situation visited in training, yet a pair (s, c) the test needs is not: s' = c here."""
    p_s = np.zeros((2, 1, 2, 2))
    p_s[:, :, 0, 0] = p_s[:, :, 1, 1] = 1.0
    mdp = FiniteCSMDP(P_s=p_s, R=np.ones((2, 1, 2)), gamma=0.5, mu_s=[1.0, 0.0])
    stay = SituationChain(P=np.eye(2))
    switch = SituationChain(P=[[0.0, 1.0], [1.0, 0.0]])
    assert visitation_coverage([stay], switch) and not visitation_coverage([stay], switch, mdp=mdp)
    np.testing.assert_array_equal(unvisited([stay], switch, mdp=mdp), [[False, False], [True, False]])
    np.testing.assert_array_equal(reachable_pairs(mdp, stay), [[True, True], [False, True]])

    res = off_dynamics_q_learning(mdp, [stay], switch, np.random.default_rng(4),
                                  QLearningConfig(iterations=200, num_envs=16))
    assert res.counts[1, 0, 0] == 0 and res.q[1, 0, 0] == 0.0 and res.q_star[1, 0, 0] == pytest.approx(2.0)


def test_situation_visitation_matches_pair_visitation_for_dense_state_transitions():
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
        result = visitation_coverage(chains[:2], chains[2])
        assert result == visitation_coverage(chains[:2], chains[2], mdp=mdp)
        outcomes.add(result)
    assert outcomes == {True, False}


# -- (4) relabelling from a test chain estimated from offline sequences -----------------------------
def test_sample_and_estimate_chain():
    chain = SituationChain(P=[[0.2, 0.8, 0.0], [0.0, 0.0, 1.0], [0.5, 0.0, 0.5]], init=[1.0, 0.0, 0.0])
    seq = sample_situations(chain, 400, 60, np.random.default_rng(0))
    assert seq.shape == (400, 60) and (seq[:, 0] == 0).all()
    # only transitions of the chain appear
    assert (chain.P[seq[:, :-1], seq[:, 1:]] > 0).all()
    est = estimate_chain(seq, 3)
    np.testing.assert_allclose(est.P, chain.P, atol=0.02)
    np.testing.assert_array_equal(est.init, [1.0, 0.0, 0.0])
    # exact counts on a hand-made sequence; a row never left is uniform
    est = estimate_chain(np.array([[0, 0, 1, 0, 1]]), 3)
    np.testing.assert_allclose(est.P, [[1 / 3, 2 / 3, 0.0], [1.0, 0.0, 0.0], [1 / 3, 1 / 3, 1 / 3]])
    with pytest.raises(ValueError, match="situations must be in"):
        estimate_chain(np.array([[0, 3]]), 3)
    with pytest.raises(ValueError, match="integer"):
        estimate_chain(np.array([[0.0, 1.0]]), 3)


def test_relabelling_from_estimated_chain_converges_to_its_q_star(mdp):
    """c~ ~ P_hat: Q-learning converges to Q*(P_hat), not to the test Q*; the gap between the two is
    the model error, which falls as the offline data grows (mean over 8 data seeds)."""
    down, up = shift_chain(N_C, -1, 0.9), shift_chain(N_C, +1, 0.9)
    q_star, rel = value_iteration(mdp, up), reachable_pairs(mdp, up)
    sizes = [(1, 3), (2, 25), (16, 50), (256, 50)]
    model_err = []
    for k, t in sizes:
        errs = [_rel_err(value_iteration(mdp, estimate_chain(sample_situations(up, k, t, np.random.default_rng(s)), N_C)),
                         q_star, rel) for s in range(8)]
        model_err.append(np.mean(errs))
    assert all(a > b for a, b in zip(model_err, model_err[1:])), model_err
    assert model_err[0] > 0.1 and model_err[-1] < 0.005

    for (k, t), learned_far in (((1, 3), True), ((64, 50), False)):
        p_hat = estimate_chain(sample_situations(up, k, t, np.random.default_rng(0)), N_C)
        q_hat = value_iteration(mdp, p_hat)
        res = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(1), CONFIG, relabel_chain=p_hat)
        np.testing.assert_allclose(res.q_star, q_star)                 # errors are measured to the test Q*
        assert _rel_err(res.q, q_hat, rel) < 0.02                      # converges to the estimate's Q*
        gap = _rel_err(q_hat, q_star, rel)
        assert abs(_rel_err(res.q, q_star, rel) - gap) < 0.02
        assert (gap > 0.1) if learned_far else (gap < 0.01), gap


def test_run_theory_ci_size(tmp_path):
    """`cogol reproduce theory` at CI size: the JSON table, the figure, and its numbers re-checked."""
    result = run_theory(tmp_path, TheoryExperiment(seeds=(0,), sizes=((1, 3), (64, 50)), iterations=1000, num_envs=64))
    saved = json.loads((tmp_path / "theory.json").read_text())
    assert saved["cases"] == result["cases"]
    assert (tmp_path / "theory.png").stat().st_size > 10_000
    table = {c["name"]: c for c in saved["cases"]}
    assert set(table) == {"both-hold", "shift-down-to-up", "transitions-held-never-visited", "neither-holds"}
    hold = table["shift-down-to-up"]
    assert not hold["transition_coverage"] and hold["visitation_coverage"] and hold["uncovered_transitions"]
    assert hold["error_relabel_max"] < 0.05 and hold["error_no_relabel_min"] > 0.1
    never = table["transitions-held-never-visited"]
    assert never["transition_coverage"] and not never["visitation_coverage"] and never["unvisited_situations"] == [3]
    assert never["error_relabel_max"] > 0.5 and never["never_updated_entries"] == [N_S * N_A]
    em = saved["estimated_model"]
    assert em["offline_steps"] == [3, 3200]
    assert em["model_error_mean"][0] > 10 * em["model_error_mean"][1]
    assert max(em["q_error_to_model_max"]) < 0.05


@pytest.mark.slow
def test_cogol_reproduce_theory_command(tmp_path, capsys):
    """The CLI path: `cogol reproduce theory --seeds 0` at full size with one seed (about 10 s)."""
    from cogol_ros.cli import main

    assert main(["reproduce", "theory", "--out", str(tmp_path), "--seeds", "0"]) == 0
    out = capsys.readouterr().out
    folder = tmp_path / "theory" / "10-seeds+seeds=0"  # the protocol with its seeds changed: a folder of its own
    saved = json.loads((folder / "theory.json").read_text())
    assert saved["seeds"] == [0] and (folder / "theory.png").exists() and saved["protocol"]["seeds"] == [0]
    assert "transitions-held-never-visited: transition coverage (paper) True   visitation coverage False" in out
    assert "shift-down-to-up: transition coverage (paper) False  visitation coverage True" in out
    errors = saved["estimated_model"]["model_error_mean"]
    assert len(errors) == 8 and errors[0] > 20 * errors[-1]


# -- (5) exact dynamic programming ---------------------------------------------------------------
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
        visitation_coverage([], shift_chain(N_C, 1, 0.5))
