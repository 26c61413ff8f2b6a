"""The CS-MDP environments, registered with gymnasium.

Short names (used by the CLI, checkpoints and nodes) map to gymnasium ids:
`tracking` -> `cogol/Tracking1D-v0`, `cheetah-goal` -> `cogol/CheetahGoal-v0`,
`inventory` -> `cogol/Inventory-v0`. `gymnasium.make(id)` gives one environment,
`gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")` the batched one.
`import cogol_ros` registers the ids (entry-point strings: no environment module, MuJoCo or torch is
imported until an id is made), as plugin packages such as gymnasium_robotics do.

Situations from outside (a ROS feed, a replayed recording) reach an environment through an injected
`SituationSource` (`reset(options={"situation_source": ...})`), so `step(action)` keeps gymnasium's
signature and the wrappers `gymnasium.make` adds work on that path too.
"""
from __future__ import annotations

import importlib

import gymnasium as gym

from cogol_ros.envs.csmdp import (BatchedCSMDP, CSMDPSpec, FeedSource, ReplaySource, SingleCSMDPEnv,
                                  SituationProcess, SituationSource)

# short name -> (gymnasium id, module, name of the single-env class, name of the batched class)
ENVS = {
    "tracking": ("cogol/Tracking1D-v0", "cogol_ros.envs.tracking", "Tracking1DEnv", "Tracking1DVec"),
    "cheetah-goal": ("cogol/CheetahGoal-v0", "cogol_ros.envs.cheetah_goal", "CheetahGoalEnv", "CheetahGoalVec"),
    "inventory": ("cogol/Inventory-v0", "cogol_ros.envs.inventory", "InventoryEnv", "InventoryVec"),
}


def register() -> None:
    """Register every id with gymnasium (idempotent: ids already registered are left as they are)."""
    for gym_id, mod, single, vec in ENVS.values():
        if gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point=f"{mod}:{single}", vector_entry_point=f"{mod}:{vec}")


register()


def _module(name: str):
    if name not in ENVS:
        raise KeyError(f"unknown environment {name!r}; known: {', '.join(ENVS)}")
    return importlib.import_module(ENVS[name][1])


def get_spec(name: str, **kwargs) -> CSMDPSpec:
    """The CSMDPSpec of an environment (some, like inventory, depend on constructor kwargs)."""
    mod = _module(name)
    return mod.make_spec(**kwargs) if hasattr(mod, "make_spec") else mod.SPEC


def make_vec(name: str, num_envs: int = 1, **kwargs) -> BatchedCSMDP:
    """N environments stepped as one batch (same-step autoreset)."""
    return getattr(_module(name), ENVS[name][3])(num_envs=num_envs, **kwargs)


def make(name: str, **kwargs) -> SingleCSMDPEnv:
    """One environment with the gymnasium Env API."""
    return getattr(_module(name), ENVS[name][2])(**kwargs)


def situation_process(name: str, **kwargs) -> SituationProcess:
    """The situation process of an environment, for offline data without an agent."""
    return make_vec(name, num_envs=1, **kwargs).process


__all__ = ["ENVS", "BatchedCSMDP", "CSMDPSpec", "FeedSource", "ReplaySource", "SingleCSMDPEnv",
           "SituationProcess", "SituationSource", "get_spec", "make", "make_vec", "register", "situation_process"]
