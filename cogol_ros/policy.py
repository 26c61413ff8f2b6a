"""The deployable policy: numpy in, numpy out, no grad, with a streaming belief.

This is the object the belief and policy nodes call and the one `cogol eval` uses, so a rollout through
ROS and an offline evaluation of the same seed and checkpoint take the same actions. It loads from a
checkpoint alone: no environment is built.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from cogol_ros import checkpoint
from cogol_ros.belief import StreamingBelief
from cogol_ros.sac import SAC, SACConfig
from cogol_ros.vae import ContextVAE, VAEConfig


class Policy:
    """A trained agent with the layouts it was trained on (`meta`) and N belief streams."""

    def __init__(self, agent: SAC, vae: ContextVAE | None, meta: dict[str, Any], num_streams: int = 1):
        self.agent, self.vae, self.meta = agent, vae, meta
        self.algo: str = meta["algo"]
        self.state_dim = len(meta["state_names"])
        self.situation_dim = len(meta["situation_names"])
        self.action_dim = len(meta["action_names"])
        self.z_dim = len(meta["z_names"])
        self.belief_dim = int(meta.get("belief_dim", 0))
        self.safe_action = np.clip(np.zeros(self.action_dim), meta["action_low"], meta["action_high"])
        self.beliefs = StreamingBelief(vae, num_streams) if vae is not None else None
        self.num_streams = num_streams

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1) -> "Policy":
        tensors, meta = checkpoint.load(path, kind="policy")
        for key in ("algo", "obs_layout", "state_names", "situation_names", "action_names", "config"):
            if key not in meta:
                raise checkpoint.CheckpointError(f"{path}: metadata lacks {key!r}")
        cfg = meta["config"]
        agent = SAC(len(meta["obs_layout"]), len(meta["action_names"]), np.asarray(meta["action_low"]),
                    np.asarray(meta["action_high"]), SACConfig(**cfg["sac"]), seed=0)
        sac_t = {k[4:]: v for k, v in tensors.items() if k.startswith("sac.")}
        full = agent.state_dict()
        checkpoint.check_shapes(path, sac_t, {k: v for k, v in full.items() if k in deploy_keys(full)})
        agent.load_state_dict({**full, **sac_t})
        vae = None
        if meta.get("belief_dim", 0):
            vae = ContextVAE(VAEConfig(**cfg["vae"]))
            vae_t = {k[4:]: v for k, v in tensors.items() if k.startswith("vae.")}
            checkpoint.check_shapes(path, vae_t, vae.state_dict())
            vae.load_state_dict(vae_t)
            vae.eval()
        return cls(agent, vae, meta, num_streams)

    @property
    def uses_belief(self) -> bool:
        return self.beliefs is not None

    def reset(self, idx: np.ndarray | None = None) -> None:
        """A new episode on streams `idx` (all by default): the belief forgets its history."""
        if self.beliefs is not None:
            self.beliefs.reset(idx)

    def _check(self, name: str, x: Any, dim: int, n: int | None = None) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.ndim == 1:
            a = a[None]
        if a.ndim != 2 or a.shape[1] != dim or (n is not None and a.shape[0] != n):
            raise ValueError(f"{name} must have {dim} channels"
                             f"{'' if n is None else f' for {n} streams'}, got shape {np.shape(x)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} holds NaN or Inf")
        return a

    def update_belief(self, situation: Any, idx: np.ndarray | None = None) -> np.ndarray:
        """Feed c_t of each stream; returns b_t (n, belief_dim). Empty for algos without a belief."""
        c = self._check("situation", situation, self.situation_dim)
        if self.beliefs is None:
            return np.zeros((len(c), 0))
        return self.beliefs.update(c, idx)

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        """The deterministic action for (s_t, c_t, b_t) (or (s_t, c_t, z) for the oracle), (n, action_dim)."""
        s = self._check("state", state, self.state_dim)
        c = self._check("situation", situation, self.situation_dim, len(s))
        parts = [s, c]
        if self.algo in ("cogol", "cogol-no-offdyn"):
            parts.append(self._check("belief", belief, self.belief_dim, len(s)))
        elif self.algo == "oracle":
            if z is None:
                raise ValueError("the oracle policy needs z")
            parts.append(self._check("z", z, self.z_dim, len(s)))
        action = self.agent.act(np.concatenate(parts, axis=1), deterministic=True)
        if not np.all(np.isfinite(action)):  # never hand a NaN to an actuator
            raise FloatingPointError("policy produced a non-finite action")
        return action

    def step(self, state: Any, situation: Any, z: Any = None) -> np.ndarray:
        """Belief update with c_t, then the action: one control step of all streams."""
        belief = self.update_belief(situation) if self.uses_belief else None
        return self.act_from(state, situation, belief, z)


def deploy_keys(state: dict[str, torch.Tensor]) -> list[str]:
    """The entries of a SAC state that acting needs (not optimiser moments nor generators)."""
    return [k for k in state if not k.startswith(("optim.", "rng."))]
