"""Off-dynamics relabelling (Algorithm 1 of the COGOL paper).

Every tuple (s, c, b, a, r, s', c', b') collected in a training environment is stored a second time as
(s, c, b~, a, r, s', c~, b~): b~ is the full-sequence belief of a random offline *test* sequence and
c~ ~ p_theta(. | c, z~) with z~ drawn from that belief. s' and r stay valid because the state transition
p(s'|s,a,c) and the reward r(s,a,c) do not depend on the situation dynamics; only the situation's next
value is re-imagined under the test dynamics, which is what lets the critic learn test-environment values
without an agent ever acting there.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from cogol_ros.learn.vae import ContextVAE


class TestBeliefs(NamedTuple):
    """Full-sequence beliefs of the offline test sequences: mean and log-variance, (M, latent_dim)."""

    mean: torch.Tensor
    logvar: torch.Tensor


@torch.no_grad()
def full_sequence_beliefs(vae: ContextVAE, sequences: np.ndarray) -> TestBeliefs:
    """q_phi(z | c_1:T) of each offline sequence (M, T, dc), taken at its last step."""
    mean, logvar = vae.beliefs(torch.tensor(np.asarray(sequences), dtype=torch.float32))
    return TestBeliefs(mean[:, -1].clone(), logvar[:, -1].clone())


@torch.no_grad()
def relabel(vae: ContextVAE, beliefs: TestBeliefs, situation: np.ndarray,
            generator: torch.Generator, index: torch.Tensor | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For N collected tuples with situations c (N, dc): (b~ (N, belief_dim), c~ (N, dc)).

    Each tuple gets its own random test sequence j (`index`: the caller's draw of them, as this one draws, for a
    check that must know which); z~ ~ N(mean_j, var_j); c~ ~ p_theta(. | c, z~).
    """
    n = len(situation)
    j = torch.randint(len(beliefs.mean), (n,), generator=generator) if index is None else index
    mean, logvar = beliefs.mean[j], beliefs.logvar[j]
    z = mean + torch.exp(0.5 * logvar) * torch.randn(mean.shape, generator=generator)
    c_next = vae.sample_next(torch.as_tensor(situation, dtype=torch.float32), z, generator=generator)
    b = vae.belief_vector(mean, logvar)
    return b.numpy().astype(np.float64), c_next.numpy().astype(np.float64)
