"""`cogol reproduce theory`: Theorem 3.1 on a finite CS-MDP, its condition as stated and as needed.

Two parts, both on `example_csmdp()` (3 states, 2 actions, 4 situations, a reward bonus in situation 3)
with the test chain moving up (c -> c+1 mod 4 with prob. 0.9):

* cases: the four combinations of the paper's transition-coverage condition and the visitation
  condition (`coverage_cases()`), each with the relative error of relabelled (eq. 5) and of plain
  Q-learning to the test Q* after the same number of tuples.
* estimated model: K offline test sequences of length T, P_hat estimated from them, tuples from the
  moving-down training chain relabelled with c~ ~ P_hat. The exact limit error |Q*(P_hat) - Q*_test|
  (value iteration) and the error of the learned Q to Q*_test and to Q*(P_hat), against K*T.

Errors are max over D_test x A of |Q - Q_ref| divided by max |Q_ref| (`relative_error`).
Writes theory.json and theory.png.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lab.reproduce.results import write_result

from cogol_ros.theory import (
    QLearningConfig,
    coverage_cases,
    estimate_chain,
    example_csmdp,
    off_dynamics_q_learning,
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

SIZES: tuple[tuple[int, int], ...] = ((1, 3), (1, 10), (2, 25), (4, 50), (16, 50), (64, 50), (256, 50), (1024, 50))
"""(K sequences, T situations each) of offline test data."""


@dataclass
class TheoryExperiment:
    """Both parts (module docstring) over `seeds`; Q-learning runs `iterations` batches of `num_envs` tuples.
    Seed i draws the Q-learning randomness from default_rng(i) and the offline data of size (K, T) from
    default_rng(1000 + i). One protocol, "10-seeds"."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {"10-seeds": {}}
    BASE: ClassVar[str] = "10-seeds"
    HEADLINE: ClassVar[str] = "10-seeds"
    """The protocol the summary of docs/results.md quotes."""

    seeds: tuple[int, ...] = tuple(range(10))
    sizes: tuple[tuple[int, int], ...] = SIZES
    iterations: int = 4000
    num_envs: int = 256
    p_move: float = 0.9
    """The test chain's probability of moving up (the training chains' of moving down)."""
    version: str = BASE

    def __post_init__(self):
        self.seeds = tuple(int(s) for s in self.seeds)
        self.sizes = tuple((int(k), int(t)) for k, t in self.sizes)
        if not self.seeds or not self.sizes:
            raise ValueError("theory: needs at least one seed and one offline data size")


def run_theory(out_dir: str | Path, exp: TheoryExperiment | None = None) -> dict[str, Any]:
    """Both parts over the protocol's seeds; writes theory.json and theory.png into out_dir."""
    t0 = time.perf_counter()
    exp = exp or TheoryExperiment()
    seeds, sizes, iterations, num_envs, p_move = list(exp.seeds), exp.sizes, exp.iterations, exp.num_envs, exp.p_move
    mdp = example_csmdp()
    cfg = QLearningConfig(iterations=iterations, num_envs=num_envs, record_every=max(1, iterations // 50))
    plain_cfg = QLearningConfig(iterations=iterations, num_envs=num_envs, record_every=cfg.record_every, relabel=False)

    cases = []
    for case in coverage_cases(p_move).values():
        train = list(case.train)
        err, err_plain, never = [], [], []
        for s in seeds:
            res = off_dynamics_q_learning(mdp, train, case.test, np.random.default_rng(s), cfg)
            plain = off_dynamics_q_learning(mdp, train, case.test, np.random.default_rng(s), plain_cfg)
            err.append(relative_error(res.q, res.q_star, res.relevant))
            err_plain.append(relative_error(plain.q, plain.q_star, plain.relevant))
            never.append(int(((res.counts == 0) & res.relevant[:, :, None]).sum()))
        cases.append({
            "name": case.name, "what": case.what,
            "transition_coverage": transition_coverage(train, case.test),
            "visitation_coverage": visitation_coverage(train, case.test),
            "visitation_coverage_pairs": visitation_coverage(train, case.test, mdp=mdp),
            "uncovered_transitions": [list(map(int, ij)) for ij in np.argwhere(uncovered_transitions(train, case.test))],
            "unvisited_situations": [int(c) for c in np.flatnonzero(unvisited(train, case.test))],
            "error_relabel": err, "error_relabel_max": max(err),
            "error_no_relabel": err_plain, "error_no_relabel_min": min(err_plain),
            "never_updated_entries": never,
        })

    up, down = shift_chain(4, +1, p_move), shift_chain(4, -1, p_move)
    q_star, relevant = value_iteration(mdp, up), reachable_pairs(mdp, up)
    model_err, q_err_true, q_err_model = [], [], []
    for k, t in sizes:
        row_m, row_t, row_h = [], [], []
        for s in seeds:
            p_hat = estimate_chain(sample_situations(up, int(k), int(t), np.random.default_rng(1000 + s)), 4)
            q_hat = value_iteration(mdp, p_hat)
            res = off_dynamics_q_learning(mdp, [down], up, np.random.default_rng(s), cfg, relabel_chain=p_hat)
            row_m.append(relative_error(q_hat, q_star, relevant))
            row_t.append(relative_error(res.q, q_star, relevant))
            row_h.append(relative_error(res.q, q_hat, relevant))
        model_err.append(row_m)
        q_err_true.append(row_t)
        q_err_model.append(row_h)

    result = {
        "experiment": "theory", "protocol": asdict(exp), "seeds": seeds, "p_move": p_move,
        "mdp": {"states": mdp.n_states, "actions": mdp.n_actions, "situations": mdp.n_situations,
                "gamma": mdp.gamma, "built_by": "cogol_ros.theory.example_csmdp(seed=0)"},
        "q_learning": {"iterations": iterations, "num_envs": num_envs, "tuples": iterations * num_envs,
                       "lr_omega": cfg.lr_omega, "epsilon": cfg.epsilon, "reset_prob": cfg.reset_prob},
        "error": "max over D_test x A of |Q - Q_ref| / max |Q_ref|",
        "cases": cases,
        "estimated_model": {
            "train": "shift down (p_move)", "test": "shift up (p_move)",
            "sizes": [[int(k), int(t)] for k, t in sizes], "offline_steps": [int(k) * int(t) for k, t in sizes],
            "model_error": model_err, "model_error_mean": [float(np.mean(r)) for r in model_err],
            "q_error_to_test": q_err_true, "q_error_to_test_mean": [float(np.mean(r)) for r in q_err_true],
            "q_error_to_model": q_err_model, "q_error_to_model_max": [float(np.max(r)) for r in q_err_model],
        },
        "wall_seconds": time.perf_counter() - t0,
    }
    write_result(out_dir, result, lambda path: _plot_theory(result, path))
    return result


def _plot_theory(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    em = result["estimated_model"]
    n = np.asarray(em["offline_steps"], dtype=float)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for key, label, style in (("model_error", "|Q*(P_hat) - Q*_test| (exact limit)", "o-"),
                              ("q_error_to_test", "|Q learned - Q*_test|", "s-"),
                              ("q_error_to_model", "|Q learned - Q*(P_hat)|", "^--")):
        v = np.asarray(em[key])
        line = ax.loglog(n, v.mean(axis=1), style, label=label)[0]
        ax.fill_between(n, v.min(axis=1), v.max(axis=1), color=line.get_color(), alpha=0.15)
    ref = em["model_error_mean"][0] * np.sqrt(n[0] / n)
    ax.loglog(n, ref, ":", color="gray", label="slope -1/2")
    ax.set(xlabel="offline test situations K x T", ylabel="relative max error on D_test",
           title=f"relabelling from an estimated test chain ({len(result['seeds'])} seeds, min-max band)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
