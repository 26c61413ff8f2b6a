"""Numerical checks of the COGOL theory on finite CS-MDPs (pure numpy, independent of the rest of
the library): Theorem 3.1, its coverage condition as the paper states it (`transition_coverage`) and
the condition off-dynamics Q-learning actually needs (`visitation_coverage`), and relabelling from a
test model estimated from offline sequences. `cogol reproduce theory` runs them (docs/theory.md)."""
from cogol_ros.theory.tabular import (
    CoverageCase,
    FiniteCSMDP,
    QLearningConfig,
    QLearningResult,
    SituationChain,
    bellman_backup,
    coverage_cases,
    estimate_chain,
    example_csmdp,
    joint_transition,
    off_dynamics_q_learning,
    random_csmdp,
    reachable_pairs,
    reachable_situations,
    relative_error,
    sample_situations,
    shift_chain,
    transition_coverage,
    uncovered_transitions,
    unvisited,
    value_iteration,
    visitation_coverage,
)

__all__ = ["CoverageCase", "FiniteCSMDP", "QLearningConfig", "QLearningResult", "SituationChain", "bellman_backup",
           "coverage_cases", "estimate_chain", "example_csmdp", "joint_transition", "off_dynamics_q_learning",
           "random_csmdp", "reachable_pairs", "reachable_situations", "relative_error", "sample_situations",
           "shift_chain", "transition_coverage", "uncovered_transitions", "unvisited", "value_iteration",
           "visitation_coverage"]
