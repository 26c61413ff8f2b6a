"""Numerical checks of the COGOL theory on finite CS-MDPs (pure numpy, independent of the rest of
the library): Theorem 3.1, off-dynamics Q-learning converges to the test Q* under coverage."""
from cogol_ros.theory.tabular import (
    FiniteCSMDP,
    QLearningConfig,
    QLearningResult,
    SituationChain,
    bellman_backup,
    covered,
    joint_transition,
    off_dynamics_q_learning,
    random_csmdp,
    reachable_pairs,
    reachable_situations,
    shift_chain,
    uncovered,
    value_iteration,
)

__all__ = ["FiniteCSMDP", "QLearningConfig", "QLearningResult", "SituationChain", "bellman_backup",
           "covered", "joint_transition", "off_dynamics_q_learning", "random_csmdp", "reachable_pairs",
           "reachable_situations", "shift_chain", "uncovered", "value_iteration"]
