"""Theorem 3.1 of the COGOL paper, checked numerically on finite CS-MDPs.

Setting. A finite CS-MDP has states S, actions A and situations C, a state transition
P_s(s'|s, a, c), a reward R(s, a, c) and a discount gamma. Environments differ only in their situation
chain: an initial distribution mu_z(c) and a transition matrix P_z(c'|c). Together with an initial
state distribution mu_s they make the joint MDP over (s, c) with

    T_z((s', c') | (s, c), a) = P_s(s'|s, a, c) P_z(c'|c).

Off-dynamics Q-learning (paper eq. 5). Tuples (s, c, a, r, s') are collected online in the *training*
environments; each is relabelled for the *test* environment with c~ ~ P_test(.|c) and

    Q(s, c, a) <- Q(s, c, a) + lr * (r + gamma * max_a' Q(s', c~, a') - Q(s, c, a)).

Why it works: s' is drawn from P_s(.|s, a, c), which does not involve the situation chain, and c~ is
drawn independently from P_test(.|c), so given (s, c, a) the target is an unbiased sample of the
*test* Bellman optimality operator. Which environment produced the tuple only decides how often each
(s, c, a) is updated, never what the update converges to.

Theorem 3.1 as the paper states it. Off-dynamics Q-learning converges to the test Q* if, for every
test transition (c, c') with p_test(c'|c) > 0, some training matrix has p_train(c'|c) > 0. That is
`transition_coverage` below, checked exactly as written (on the matrices, every entry, no initial
distributions, no reachability).

What this module finds (tests/test_theorem31.py, `cogol reproduce theory`). Read literally, the
paper's condition is neither necessary nor sufficient for the update above:

* Not necessary: relabelling draws c~ from p_test itself, so the training transitions never enter the
  target; a training chain that only moves *down* trains the Q* of a test chain that moves *up*, though
  no test transition (c, c+1) has positive training probability (`coverage_cases()["shift-down-to-up"]`).
* Not sufficient: the training matrices can hold every test transition while no training chain ever
  visits some situation the test chain needs (the transition is in a row the chain never reaches);
  Q there is never updated (`coverage_cases()["transitions-held-never-visited"]`).

The condition relabelling does need is about visitation (sources of transitions, not transitions).
Let D_test be the set of pairs (s, c) reachable under the test MDP from mu_s x mu_test with any
actions (every (s, c) whose Q* the test MDP can ever need: it is closed under test successors, so Q*
on D_test depends on nothing outside it). Let R_train be the union over the training environments of
the pairs reachable from mu_s x mu_z under T_z with any actions. With an exploratory behaviour policy
(every action has positive probability) and episode restarts, every pair of R_train, with every
action, is updated infinitely often.

    visitation coverage  <=>  D_test is a subset of R_train.

* Sufficient: if it holds, Q restricted to D_test x A is asynchronous stochastic approximation of a
  gamma-contraction whose fixed point is Q*_test on D_test (its targets only read Q on D_test), so
  with per-entry step sizes n^-omega, omega in (0.5, 1], Q -> Q*_test on D_test x A almost surely.
* Necessary: if some (s, c) in D_test is outside R_train, no tuple ever starts there, so Q(s, c, .)
  keeps its initial value forever (and every pair that bootstraps from it is biased too); Q cannot
  converge to Q* unless Q* happens to equal the initial value there.

The situation-level form: every situation the test chain can visit (equivalently, every source c of a
test transition (c, c') that the test process can take) is visited by some training chain. It is
necessary for the condition above, and sufficient when the state side does not restrict the pairs:
mu_s has full support and from every (s, c) every s' is reachable in one step under some action
(e.g. P_s > 0 everywhere, as `random_csmdp` draws it). `visitation_coverage(..., mdp=None)` checks
this form, `visitation_coverage(..., mdp=mdp)` the exact one.

An estimated model. In COGOL p_test is not known: it is learned from offline situation sequences of
the test environments. Relabelling with c~ drawn from an estimate P_hat is the same update for the
MDP whose situation chain is P_hat, so under visitation coverage it converges to Q*(P_hat), not to
Q*_test; the error to Q*_test is ||Q*(P_hat) - Q*_test||, which shrinks as the offline data grows
(`estimate_chain`, `off_dynamics_q_learning(..., relabel_chain=P_hat)`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

_ATOL = 1e-8


def _check_stochastic(p: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{name} must be finite and non-negative")
    sums = p.sum(axis=-1)
    if not np.allclose(sums, 1.0, atol=_ATOL):
        worst = float(np.max(np.abs(sums - 1.0)))
        raise ValueError(f"{name} must sum to 1 over its last axis (worst deviation {worst:.3g})")
    return p


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class FiniteCSMDP:
    """The situation-independent part of a finite CS-MDP (shared by every environment)."""

    P_s: np.ndarray
    """State transition P_s[s, a, c, s'] = p(s'|s, a, c), shape (S, A, C, S)."""
    R: np.ndarray
    """Reward R[s, a, c] = r(s, a, c), shape (S, A, C)."""
    gamma: float
    """Discount factor in [0, 1)."""
    mu_s: np.ndarray | None = None
    """Initial state distribution (S,); None means uniform."""

    def __post_init__(self):
        p = np.asarray(self.P_s, dtype=np.float64)
        if p.ndim != 4 or p.shape[0] != p.shape[3] or min(p.shape) < 1:
            raise ValueError(f"P_s must have shape (S, A, C, S), got {p.shape}")
        object.__setattr__(self, "P_s", _frozen(_check_stochastic(p, "P_s")))
        r = np.asarray(self.R, dtype=np.float64)
        if r.shape != p.shape[:3] or not np.all(np.isfinite(r)):
            raise ValueError(f"R must be finite with shape {p.shape[:3]} (S, A, C), got {r.shape}")
        object.__setattr__(self, "R", _frozen(r))
        if not 0.0 <= float(self.gamma) < 1.0:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        object.__setattr__(self, "gamma", float(self.gamma))
        mu = np.full(p.shape[0], 1.0 / p.shape[0]) if self.mu_s is None else np.asarray(self.mu_s, np.float64)
        if mu.shape != (p.shape[0],):
            raise ValueError(f"mu_s must have shape ({p.shape[0]},), got {mu.shape}")
        object.__setattr__(self, "mu_s", _frozen(_check_stochastic(mu, "mu_s")))

    @property
    def n_states(self) -> int:
        return self.P_s.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P_s.shape[1]

    @property
    def n_situations(self) -> int:
        return self.P_s.shape[2]


@dataclass(frozen=True, eq=False)
class SituationChain:
    """One environment's situation process p_z: where c starts and how it moves."""

    P: np.ndarray
    """Transition matrix P[c, c'] = p_z(c'|c), shape (C, C), rows sum to 1."""
    init: np.ndarray | None = None
    """Distribution of the first situation (C,); None means uniform."""

    def __post_init__(self):
        p = np.asarray(self.P, dtype=np.float64)
        if p.ndim != 2 or p.shape[0] != p.shape[1] or p.shape[0] < 1:
            raise ValueError(f"situation chain P must be square (C, C), got {p.shape}")
        object.__setattr__(self, "P", _frozen(_check_stochastic(p, "situation chain P")))
        mu = np.full(p.shape[0], 1.0 / p.shape[0]) if self.init is None else np.asarray(self.init, np.float64)
        if mu.shape != (p.shape[0],):
            raise ValueError(f"situation chain init must have shape ({p.shape[0]},), got {mu.shape}")
        object.__setattr__(self, "init", _frozen(_check_stochastic(mu, "situation chain init")))

    @property
    def n_situations(self) -> int:
        return self.P.shape[0]


def _matrix(chain: SituationChain | np.ndarray, mdp: FiniteCSMDP) -> np.ndarray:
    p = chain.P if isinstance(chain, SituationChain) else _check_stochastic(chain, "situation chain")
    if p.shape != (mdp.n_situations, mdp.n_situations):
        raise ValueError(f"situation chain must be ({mdp.n_situations}, {mdp.n_situations}) "
                         f"to match the MDP's situations, got {p.shape}")
    return p


# -- generators ----------------------------------------------------------------------------------
def random_csmdp(n_states: int, n_actions: int, n_situations: int, rng: np.random.Generator,
                 gamma: float = 0.9, concentration: float = 1.0) -> FiniteCSMDP:
    """A random CS-MDP: Dirichlet(concentration) state transitions (dense, so every state is reachable
    in one step) and rewards uniform in [0, 1)."""
    if min(n_states, n_actions, n_situations) < 1:
        raise ValueError(f"sizes must be >= 1, got S={n_states}, A={n_actions}, C={n_situations}")
    if concentration <= 0:
        raise ValueError(f"concentration must be > 0, got {concentration}")
    p_s = rng.dirichlet(np.full(n_states, concentration), size=(n_states, n_actions, n_situations))
    return FiniteCSMDP(P_s=p_s, R=rng.uniform(size=(n_states, n_actions, n_situations)), gamma=gamma)


def shift_chain(n_situations: int, shift: int, p_move: float, support: Sequence[int] | None = None,
                init: np.ndarray | None = None) -> SituationChain:
    """A situation that cycles through `support` (default: all situations, in order): from the k-th
    member it moves `shift` members along (mod the support size) with probability p_move, else stays.
    shift = +1 is "moving up", -1 "moving down"; situations outside the support are left absorbing
    and, with the default init (uniform over the support), never visited."""
    sup = list(range(n_situations)) if support is None else [int(c) for c in support]
    if len(set(sup)) != len(sup) or not sup or min(sup) < 0 or max(sup) >= n_situations:
        raise ValueError(f"support must be distinct situations in [0, {n_situations}), got {support}")
    if not 0.0 <= p_move <= 1.0:
        raise ValueError(f"p_move must be in [0, 1], got {p_move}")
    p = np.eye(n_situations)
    for k, c in enumerate(sup):
        p[c, c] = 1.0 - p_move
        p[c, sup[(k + shift) % len(sup)]] += p_move
    if init is None:
        init = np.zeros(n_situations)
        init[sup] = 1.0 / len(sup)
    return SituationChain(P=p, init=init)


# -- exact dynamic programming ---------------------------------------------------------------------
def joint_transition(mdp: FiniteCSMDP, chain: SituationChain | np.ndarray) -> np.ndarray:
    """T[(s, c), a, (s', c')] = P_s(s'|s, a, c) P_z(c'|c), shape (S*C, A, S*C), index s * C + c."""
    pc = _matrix(chain, mdp)
    s, a, c = mdp.P_s.shape[:3]
    t = np.einsum("sacq,cd->scaqd", mdp.P_s, pc)
    return t.reshape(s * c, a, s * c)


def bellman_backup(mdp: FiniteCSMDP, chain: SituationChain | np.ndarray, q: np.ndarray) -> np.ndarray:
    """(B Q)(s, c, a) = R(s, a, c) + gamma sum_{s', c'} P_s(s'|s, a, c) P_z(c'|c) max_a' Q(s', c', a')."""
    pc = _matrix(chain, mdp)
    v = q.max(axis=-1)                                   # (S, C)
    next_v = v @ pc.T                                    # [s', c] = sum_c' P_z(c'|c) V(s', c')
    ev = np.einsum("sacq,qc->sac", mdp.P_s, next_v)      # (S, A, C)
    return np.transpose(mdp.R + mdp.gamma * ev, (0, 2, 1))


def value_iteration(mdp: FiniteCSMDP, chain: SituationChain | np.ndarray, tol: float = 1e-10,
                    max_iter: int = 100_000) -> np.ndarray:
    """Q* (S, C, A) of the joint MDP, to within `tol` in max norm.

    Stops when ||Q_k+1 - Q_k|| <= tol (1 - gamma) / gamma, which bounds ||Q_k+1 - Q*|| by tol."""
    if tol <= 0:
        raise ValueError(f"tol must be > 0, got {tol}")
    q = np.zeros((mdp.n_states, mdp.n_situations, mdp.n_actions))
    threshold = tol * (1.0 - mdp.gamma) / max(mdp.gamma, 1e-300)
    for _ in range(max_iter):
        q_next = bellman_backup(mdp, chain, q)
        if np.max(np.abs(q_next - q)) <= threshold:
            return q_next
        q = q_next
    raise RuntimeError(f"value iteration did not reach tol={tol} in {max_iter} iterations")


# -- coverage --------------------------------------------------------------------------------------
def reachable_situations(chain: SituationChain) -> np.ndarray:
    """Situations the chain can ever visit from its initial distribution, (C,) bool."""
    return _closure(chain.init > 0, chain.P > 0)


def reachable_pairs(mdp: FiniteCSMDP, chain: SituationChain) -> np.ndarray:
    """Pairs (s, c) the joint MDP can visit from mu_s x init under some actions, (S, C) bool."""
    start = np.outer(mdp.mu_s > 0, chain.init > 0).ravel()
    edges = joint_transition(mdp, chain).max(axis=1) > 0
    return _closure(start, edges).reshape(mdp.n_states, mdp.n_situations)


def _closure(start: np.ndarray, edges: np.ndarray) -> np.ndarray:
    seen = start.copy()
    frontier = start.copy()
    while frontier.any():
        nxt = edges[frontier].any(axis=0) & ~seen
        seen |= nxt
        frontier = nxt
    return seen


def uncovered_transitions(train_chains: Sequence[SituationChain | np.ndarray],
                          test_chain: SituationChain | np.ndarray) -> np.ndarray:
    """The test transitions (c, c') that the paper's condition finds uncovered, (C, C) bool:
    p_test(c'|c) > 0 and p_train(c'|c) = 0 in every training matrix."""
    mats = [ch.P if isinstance(ch, SituationChain) else _check_stochastic(ch, "training situation matrix")
            for ch in train_chains]
    test = test_chain.P if isinstance(test_chain, SituationChain) else _check_stochastic(test_chain, "test situation matrix")
    if not mats:
        raise ValueError("need at least one training situation chain")
    shapes = {m.shape for m in mats + [test]}
    if len(shapes) != 1 or test.ndim != 2 or test.shape[0] != test.shape[1]:
        raise ValueError(f"all situation matrices must be square and the same size, got {sorted(shapes)}")
    return (test > 0) & ~np.logical_or.reduce([m > 0 for m in mats])


def transition_coverage(train_chains: Sequence[SituationChain | np.ndarray],
                        test_chain: SituationChain | np.ndarray) -> bool:
    """The coverage condition of Theorem 3.1 exactly as the paper writes it: every test transition
    (c, c') with p_test(c'|c) > 0 has some training matrix with p_train(c'|c) > 0. On the matrices
    alone (initial distributions and reachability play no part). Neither necessary nor sufficient
    for convergence of eq. (5): see the module docstring and `coverage_cases`."""
    return not bool(uncovered_transitions(train_chains, test_chain).any())


def unvisited(train_chains: Sequence[SituationChain], test_chain: SituationChain,
              mdp: FiniteCSMDP | None = None) -> np.ndarray:
    """What the test MDP needs but no training environment visits: with mdp, the (S, C) bool mask of
    pairs in D_test minus R_train; without, the (C,) mask of such situations."""
    chains = _check_chains(train_chains, test_chain, mdp)
    if mdp is None:
        train = np.logical_or.reduce([reachable_situations(ch) for ch in chains])
        return reachable_situations(test_chain) & ~train
    train = np.logical_or.reduce([reachable_pairs(mdp, ch) for ch in chains])
    return reachable_pairs(mdp, test_chain) & ~train


def visitation_coverage(train_chains: Sequence[SituationChain], test_chain: SituationChain,
                        mdp: FiniteCSMDP | None = None) -> bool:
    """The condition eq. (5) needs (not the paper's, see the module docstring): with mdp the exact
    pair condition D_test within R_train, without it the situation-level one (every situation the
    test chain can visit is visited by some training chain)."""
    return not bool(unvisited(train_chains, test_chain, mdp).any())


def _check_chains(train_chains: Sequence[SituationChain], test_chain: SituationChain,
                  mdp: FiniteCSMDP | None) -> list[SituationChain]:
    chains = list(train_chains)
    if not chains:
        raise ValueError("need at least one training situation chain")
    if not all(isinstance(ch, SituationChain) for ch in chains + [test_chain]):
        raise ValueError("situation chains must be SituationChain objects (they carry the initial distribution)")
    n = test_chain.n_situations if mdp is None else mdp.n_situations
    sizes = {ch.n_situations for ch in chains + [test_chain]}
    if sizes != {n}:
        raise ValueError(f"all situation chains must have {n} situations, got sizes {sorted(sizes)}")
    return chains


# -- an estimated test model -----------------------------------------------------------------------
def sample_situations(chain: SituationChain, n_sequences: int, length: int, rng: np.random.Generator) -> np.ndarray:
    """Offline situation data of one environment: n_sequences runs of `length` situations from its
    initial distribution, (n_sequences, length) int."""
    if n_sequences < 1 or length < 1:
        raise ValueError(f"n_sequences and length must be >= 1, got {n_sequences}, {length}")
    cdf = _cdf(chain.P)
    seq = np.empty((n_sequences, length), dtype=np.int64)
    seq[:, 0] = _sample(np.broadcast_to(_cdf(chain.init), (n_sequences, chain.n_situations)), rng)
    for t in range(1, length):
        seq[:, t] = _sample(cdf[seq[:, t - 1]], rng)
    return seq


def estimate_chain(sequences: np.ndarray, n_situations: int) -> SituationChain:
    """The maximum-likelihood situation chain of offline sequences (K, T): P_hat(c'|c) = transition
    counts c -> c' over the counts out of c; a situation never left in the data (no counts in its
    row) gets the uniform row, the data saying nothing about it. init: the empirical distribution of
    the first situations."""
    seq = np.asarray(sequences)
    if seq.ndim != 2 or seq.shape[1] < 1 or not np.issubdtype(seq.dtype, np.integer):
        raise ValueError(f"sequences must be a (K, T) integer array, got shape {seq.shape} dtype {seq.dtype}")
    if seq.min() < 0 or seq.max() >= n_situations:
        raise ValueError(f"situations must be in [0, {n_situations}), got [{seq.min()}, {seq.max()}]")
    counts = np.zeros((n_situations, n_situations))
    np.add.at(counts, (seq[:, :-1].ravel(), seq[:, 1:].ravel()), 1.0)
    rows = counts.sum(axis=1, keepdims=True)
    p = np.where(rows > 0, counts / np.maximum(rows, 1.0), 1.0 / n_situations)
    init = np.bincount(seq[:, 0], minlength=n_situations) / seq.shape[0]
    return SituationChain(P=p, init=init)


def relative_error(q: np.ndarray, q_ref: np.ndarray, mask: np.ndarray | None = None) -> float:
    """max |Q - Q_ref| over the (s, c) in mask (all if None) and every action, over max |Q_ref|."""
    diff = np.abs(q - q_ref) if mask is None else np.abs(q - q_ref)[mask]
    return float(diff.max() / np.abs(q_ref).max())


# -- the cases of the coverage conditions ------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CoverageCase:
    """Training and test situation chains (4 situations) for one combination of the two conditions."""

    name: str
    train: tuple[SituationChain, ...]
    test: SituationChain
    what: str


def example_csmdp(seed: int = 0, gamma: float = 0.9) -> FiniteCSMDP:
    """3 states, 2 actions, 4 situations, dense random state transitions; situation 3 carries a reward
    bonus of 2, so where c goes next matters (Q* differs between chains moving up and down)."""
    base = random_csmdp(3, 2, 4, np.random.default_rng(seed), gamma=gamma)
    reward = base.R.copy()
    reward[:, :, 3] += 2.0
    return FiniteCSMDP(P_s=base.P_s, R=reward, gamma=gamma)


def coverage_cases(p_move: float = 0.9) -> dict[str, CoverageCase]:
    """The four combinations of the paper's transition condition and the visitation condition on 4
    situations. The test chain always moves up (c -> c+1 mod 4 with p_move, else stays), from uniform."""
    n = 4
    up = shift_chain(n, +1, p_move)
    # A cycles 0 -> 1 -> 2 -> 0 (row 3, never reached, moves 3 -> 0); B swaps 0 <-> 1 (row 2, never
    # reached, moves 2 -> 3). Together they hold every test transition; neither visits 3.
    a = shift_chain(n, +1, p_move, support=[0, 1, 2]).P.copy()
    a[3] = [p_move, 0.0, 0.0, 1.0 - p_move]
    b = shift_chain(n, +1, p_move, support=[0, 1]).P.copy()
    b[2] = [0.0, 0.0, 1.0 - p_move, p_move]
    chain_a = SituationChain(P=a, init=[1 / 3, 1 / 3, 1 / 3, 0.0])
    chain_b = SituationChain(P=b, init=[0.5, 0.5, 0.0, 0.0])
    sub = [0, 1, 2]
    cases = [
        CoverageCase("both-hold", (shift_chain(n, +1, 0.5), shift_chain(n, -1, 0.5)), up,
                     "training chains move up and down (prob. 0.5); every transition and situation appears"),
        CoverageCase("shift-down-to-up", (shift_chain(n, -1, p_move),), up,
                     "training moves down, test up: no test move c -> c+1 in training, every situation visited"),
        CoverageCase("transitions-held-never-visited", (chain_a, chain_b), up,
                     "every test transition is in some training matrix, but situation 3 is never visited"),
        CoverageCase("neither-holds", (shift_chain(n, -1, p_move, support=sub), shift_chain(n, +1, p_move, support=sub)),
                     up, "training stays in {0, 1, 2}: the test moves 2 -> 3 and 3 -> 0 are missing, 3 never visited"),
    ]
    return {c.name: c for c in cases}


# -- off-dynamics Q-learning -------------------------------------------------------------------------
@dataclass(frozen=True)
class QLearningConfig:
    """Tabular (off-dynamics) Q-learning on tuples from the training environments."""

    iterations: int = 2000
    """Batches of updates; each batch takes one step in every parallel environment."""
    num_envs: int = 256
    """Parallel training environments (tuples per batch); environment i runs train_chains[i % K]."""
    lr_omega: float = 0.55
    """Per-entry step size n^-omega, n = batches that updated the entry so far; omega in (0.5, 1]
    satisfies Robbins-Monro. Tuples that hit the same entry in one batch are averaged, so the
    noise is already small and an omega near 0.5 forgets the initial Q fastest (omega = 1 is the
    classic 1/n, exponentially slow in 1/(1 - gamma))."""
    epsilon: float = 1.0
    """Behaviour policy: epsilon-greedy in the current Q (1.0 = uniform); must be > 0 to explore."""
    reset_prob: float = 0.05
    """Per-step probability of restarting an environment from mu_s x mu_z, so every reachable
    pair recurs. A restart is part of data collection, not a terminal state of the MDP."""
    relabel: bool = True
    """True: eq. (5), bootstrap from c~ ~ P_test(.|c). False: plain Q-learning on the tuples as
    collected (bootstrap from the training c'), the baseline that ignores the shift: with one
    training chain it converges to that environment's Q*; with several (and a fixed behaviour
    policy) to the Q* of their visitation-weighted mixture chain, not to the test Q*."""
    q_init: float = 0.0
    """Initial value of every Q entry (an entry that is never updated keeps it)."""
    record_every: int = 20
    """Record the error to Q*_test every this many batches (and after the last one)."""

    def __post_init__(self):
        if self.iterations < 1 or self.num_envs < 1 or self.record_every < 1:
            raise ValueError("iterations, num_envs and record_every must be >= 1, got "
                             f"{self.iterations}, {self.num_envs}, {self.record_every}")
        if not 0.5 < self.lr_omega <= 1.0:
            raise ValueError(f"lr_omega must be in (0.5, 1] (Robbins-Monro), got {self.lr_omega}")
        if not 0.0 < self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in (0, 1] so every action is tried, got {self.epsilon}")
        if not 0.0 < self.reset_prob <= 1.0:
            raise ValueError(f"reset_prob must be in (0, 1], got {self.reset_prob}")
        if not np.isfinite(self.q_init):
            raise ValueError(f"q_init must be finite, got {self.q_init}")


@dataclass(frozen=True, eq=False)
class QLearningResult:
    """The learned table and how it got there."""

    q: np.ndarray
    """Learned Q (S, C, A)."""
    q_star: np.ndarray
    """Q* of the test MDP (S, C, A), by value iteration."""
    relevant: np.ndarray
    """D_test, the pairs (s, c) the test MDP can reach (S, C) bool; errors are measured on them."""
    counts: np.ndarray
    """Tuples that started at each (s, c, a), (S, C, A)."""
    tuples: np.ndarray = field(repr=False)
    """Tuples consumed at each record, (K,)."""
    max_error: np.ndarray = field(repr=False)
    """max over D_test x A of |Q - Q*_test| at each record, (K,)."""


def _sample(cdf: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of a (N, K) table of CDFs whose last column is exactly 1."""
    u = rng.random(cdf.shape[0])
    return (cdf <= u[:, None]).sum(axis=1)


def _cdf(p: np.ndarray) -> np.ndarray:
    c = np.cumsum(p, axis=-1)
    return c / c[..., -1:]   # exact 1.0 from the last positive entry on: zero-probability tails never drawn


def off_dynamics_q_learning(mdp: FiniteCSMDP, train_chains: Sequence[SituationChain],
                            test_chain: SituationChain, rng: np.random.Generator,
                            config: QLearningConfig = QLearningConfig(),
                            relabel_chain: SituationChain | np.ndarray | None = None) -> QLearningResult:
    """Q-learning of eq. (5): collect in the training environments, relabel c~ from the test chain.

    relabel_chain: the model c~ is drawn from (default: the test chain itself, p_test known exactly);
    an estimate P_hat of p_test makes the update converge to Q*(P_hat). Errors are always measured
    against the Q* of test_chain on D_test.

    Every batch steps `num_envs` training environments once with the behaviour policy, turns each
    tuple (s, c, a, r, s', c') into the target r + gamma max_a' Q(s', c~, a') with c~ ~ P_test(.|c)
    (or c~ = c' when config.relabel is False), averages the TD errors of tuples that share an
    (s, c, a) and takes one step of size n^-omega on each touched entry. All randomness comes from rng.
    """
    chains = _check_chains(train_chains, test_chain, mdp)
    if config.num_envs < len(chains):
        raise ValueError(f"num_envs ({config.num_envs}) must be >= the number of training chains ({len(chains)})")
    n_s, n_c, n_a = mdp.n_states, mdp.n_situations, mdp.n_actions
    q_star = value_iteration(mdp, test_chain)
    relevant = reachable_pairs(mdp, test_chain)
    cdf_s = _cdf(mdp.P_s)                                       # (S, A, C, S)
    cdf_train = np.stack([_cdf(ch.P) for ch in chains])         # (K, C, C)
    cdf_init = np.stack([_cdf(ch.init) for ch in chains])       # (K, C)
    cdf_test = _cdf(test_chain.P if relabel_chain is None else _matrix(relabel_chain, mdp))
    cdf_mu_s = np.broadcast_to(_cdf(mdp.mu_s), (config.num_envs, n_s))

    env_chain = np.arange(config.num_envs) % len(chains)
    q = np.full((n_s, n_c, n_a), config.q_init, dtype=np.float64)
    updates = np.zeros(q.size, dtype=np.int64)
    counts = np.zeros(q.size, dtype=np.int64)
    s = _sample(cdf_mu_s, rng)
    c = _sample(cdf_init[env_chain], rng)
    rec_tuples, rec_error = [], []

    for it in range(1, config.iterations + 1):
        greedy = q[s, c].argmax(axis=1)
        explore = rng.random(config.num_envs) < config.epsilon
        a = np.where(explore, rng.integers(n_a, size=config.num_envs), greedy)
        r = mdp.R[s, a, c]
        s_next = _sample(cdf_s[s, a, c], rng)
        c_next = _sample(cdf_train[env_chain, c], rng)
        c_boot = _sample(cdf_test[c], rng) if config.relabel else c_next

        td = r + mdp.gamma * q[s_next, c_boot].max(axis=1) - q[s, c, a]
        flat = np.ravel_multi_index((s, c, a), q.shape)
        hits = np.bincount(flat, minlength=q.size)
        touched = hits > 0
        mean_td = np.bincount(flat, weights=td, minlength=q.size)[touched] / hits[touched]
        updates[touched] += 1
        counts += hits
        q.reshape(-1)[touched] += updates[touched] ** -config.lr_omega * mean_td

        restart = rng.random(config.num_envs) < config.reset_prob
        s = np.where(restart, _sample(cdf_mu_s, rng), s_next)
        c = np.where(restart, _sample(cdf_init[env_chain], rng), c_next)
        if it % config.record_every == 0 or it == config.iterations:
            rec_tuples.append(it * config.num_envs)
            rec_error.append(float(np.abs(q - q_star)[relevant].max()))

    return QLearningResult(q=q, q_star=q_star, relevant=relevant, counts=counts.reshape(q.shape),
                           tuples=np.asarray(rec_tuples), max_error=np.asarray(rec_error))
