"""COGOL's belief over a lost-sales problem from censored sales: the context VAE streaming q(z | sales so far).

It is trained once on sequences that the base-stock recorder of `envs.lost_sales_env` writes for problems drawn from
a `ProblemDistribution` (each situation: sales, stock-out flag, cycle length, cycle position), and read by the live
lost-sales policy (`inventory.hindsight_po`) and by the rollout learner of the lab. `belief` trains it or reads it
back from a file trained with the same settings (`BELIEF_FIELDS`), so runs that share the settings share one belief.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cogol_ros.envs.lost_sales_env import CycleSituation
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.learn import checkpoint
from cogol_ros.learn.vae import ContextVAE, VAEConfig, VAETrainer

SITUATION_DIM = 4
"""sales, stockout, cycle_length, cycle_position (censored observation)."""

BELIEF_FIELDS = ("problems", "max_lead_time", "vae", "vae_sequences", "vae_length", "vae_steps", "seed")
"""The settings a belief depends on (the fields of `CensoredBeliefConfig`, stored in its file)."""


@dataclass
class CensoredBeliefConfig:
    """What the belief is trained on and how."""

    problems: dict[str, Any] = field(default_factory=lambda: ProblemDistribution().to_dict())
    """The distribution of lost-sales problems its training sequences are drawn from."""
    max_lead_time: int = 10
    vae: dict[str, Any] = field(default_factory=lambda: {"decoder_target": "level", "latent_dim": 2})
    """`VAEConfig` fields beside the situation's dimension."""
    vae_sequences: int = 512
    vae_length: int = 500
    vae_steps: int = 1500
    seed: int = 0

    def __post_init__(self):
        ProblemDistribution.of(self.problems)
        for name in ("vae_sequences", "vae_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CensoredBeliefConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.vae_length < 2:
            raise ValueError("CensoredBeliefConfig.vae_length must be >= 2")

    @classmethod
    def of(cls, settings) -> "CensoredBeliefConfig":
        """The belief settings of any config that carries `BELIEF_FIELDS` (a learner's run)."""
        return cls(**{k: getattr(settings, k) for k in BELIEF_FIELDS})

    def vae_config(self) -> VAEConfig:
        return VAEConfig(situation_dim=SITUATION_DIM, **self.vae)


def train_belief(cfg: CensoredBeliefConfig, rng: np.random.Generator) -> ContextVAE:
    """The context VAE on recorded censored sales of the distribution's problems."""
    problems = ProblemDistribution.of(cfg.problems)
    process = CycleSituation("censored", "base_stock", problems=problems, max_lead_time=cfg.max_lead_time)
    seqs = process.sample(problems.sample(cfg.vae_sequences, rng)["z"], cfg.vae_length, rng)
    vae = ContextVAE(cfg.vae_config(), seed=cfg.seed)
    vae.fit_normalizer(torch.tensor(seqs, dtype=torch.float32))
    VAETrainer([vae]).update_seeds([seqs], cfg.vae_steps, [rng])
    vae.eval()
    return vae


def belief(cfg: CensoredBeliefConfig, path: Path) -> ContextVAE:
    """The belief of `cfg` from `path` when it was trained with the same settings, else trained (with its own
    generator, seeded by `seed`) and saved there."""
    want = json.loads(json.dumps({k: getattr(cfg, k) for k in BELIEF_FIELDS}, default=list))
    if path.exists():
        tensors, meta = checkpoint.load(path, kind="belief")
        if meta["belief_config"] == want:
            vae = ContextVAE(cfg.vae_config(), seed=cfg.seed)
            vae.load_state_dict(tensors)
            return vae.eval()
    vae = train_belief(cfg, np.random.default_rng(cfg.seed))
    checkpoint.save(path, vae.state_dict(), {"belief_config": want}, kind="belief")
    return vae
