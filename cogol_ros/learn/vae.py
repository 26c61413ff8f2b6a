"""The context VAE: infers a belief over the latent super-context z from the situation history.

Encoder q_phi(z | c_1:t): a GRU over per-step features of the situation stream, giving a diagonal
Gaussian belief (mean, log-variance) after every step. Decoder p_theta(c_t | c_t-1, z): a diagonal
Gaussian over the residual c_t - c_t-1 (`VAEConfig.decoder = "gaussian"`, the default), or a mixture
of K diagonal Gaussians over the same residual (`"mixture"`, a mixture density network) for situation
processes that jump or have heavy tails. Both work in normalised units (buffers fitted from data by
`fit_normalizer`), so inventory demand in the hundreds and unit-circle positions train alike, while
every public method takes and returns raw situations.

Why the encoder sees the residual c_t - c_t-1 next to c_t: p_z(c'|c) is a transition, so what z
changes is the step, not the position; handing the GRU the step saves it learning to difference its
own inputs (on Tracking-1D with kl_weight 1, an encoder fed c_t alone was still collapsed to the
prior after 1000 steps; with the residual it separated z within 400). The streaming state therefore carries c_t-1 beside the GRU hidden state (see
`ContextVAE.state_dim`), and `step` runs the same `nn.GRU` on a length-1 sequence, so streaming
and batch inference agree to float rounding.

Loss (paper eq. 2), per sequence: a belief step t ~ U{1..T} with z ~ q(z | c_1:t) reparametrised,
one reconstruction step tau ~ U{2..T}, and -log p(c_tau | c_tau-1, z) + kl_weight * KL(q || N(0, I)).
The likelihood is measured on the normalised residual, so its scale does not depend on the units.

The mixture decoder, why over the whole residual vector with one component index shared by all
channels (diagonal covariance inside a component) rather than an independent mixture per channel: a
jump is one event of the situation (a 2-d goal jumps in x and y at once; a promotion lifts every SKU),
and a shared index imagines it as one event, where per-channel mixtures would jump each coordinate on
its own. With K = 1 it is the Gaussian decoder exactly (the weight is 1, `mixture_nll` is
`gaussian_nll`), and independent channels stay representable (with more components). Its network
outputs, per component k, a logit, a mean and a raw log-variance (soft-clamped like the Gaussian's)
of the normalised residual given (c_t-1, z); the NLL is -logsumexp_k(log w_k + log N_k).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from cogol_ros.learn.checkpoint import SeedSlot, load_seed_adam_state, seed_adam_state

Generator = np.random.Generator | torch.Generator | None
DECODERS = ("gaussian", "mixture")
DECODER_TARGETS = ("residual", "level", "level_unread")


@dataclass
class VAEConfig:
    """Sizes and optimisation settings of the context VAE."""

    situation_dim: int
    """Channels of the situation c."""
    latent_dim: int = 2
    """Dimension of z; the belief fed to the policy has 2 * latent_dim entries (mean, variance)."""
    hidden: int = 64
    """Width of the GRU state and of the decoder MLP."""
    lr: float = 1e-3
    """Adam learning rate."""
    batch_size: int = 64
    """Sequences per optimiser step."""
    kl_weight: float = 1.0
    """Weight of KL(q(z | c_1:t) || N(0, I)) against the one-step reconstruction NLL."""
    free_bits: float = 0.0
    """KL nats per sequence not penalised (KL is replaced by max(KL, free_bits)); 0 is plain eq. 2."""
    min_logvar: float = -8.0
    """Soft lower bound on the belief log-variance (keeps the policy input bounded)."""
    max_logvar: float = 2.0
    """Soft upper bound on the belief log-variance."""
    decoder_min_logvar: float = -8.0
    """Soft lower bound on the decoder log-variance, in normalised residual units."""
    decoder_max_logvar: float = 2.0
    """Soft upper bound on the decoder log-variance, in normalised residual units."""
    window: int | None = None
    """If set, `VAETrainer` trains on random sub-sequences of this many steps (>= 2), else whole ones."""
    max_grad_norm: float | None = 10.0
    """Gradient-norm clip per optimiser step (None: no clipping)."""
    decoder: str = "gaussian"
    """p_theta(c_t | c_t-1, z): "gaussian" (one diagonal Gaussian over the residual) or "mixture"
    (`mixture_components` diagonal Gaussians over the residual, with weights given (c_t-1, z))."""
    mixture_components: int = 3
    """K of the mixture decoder (read only when decoder == "mixture"; K = 1 is the Gaussian)."""
    reconstruction_steps: int = 1
    """Transitions of each sequence whose NLL eq. 2 averages (drawn uniformly, with replacement), all decoded with
    the one z of its belief step. 1 is the paper's one random step. More steps lower the variance of the same
    objective's estimate: when the belief pays off only on rare steps (a goal that jumps 3% of the time), one step
    per sequence shows the encoder almost none of them, and the KL term wins (docs/results/cheetah.md section 3)."""
    decoder_target: str = "residual"
    """What the decoder's distribution is over: "residual", the normalised step c_t - c_t-1 (the paper's; a
    process that moves from where it is: the target's angle, the goal), or "level", the normalised c_t itself
    (a process that returns to levels set by z, e.g. demand: relabelling asks the decoder for the test
    dynamics from a *training* c, and a residual carries that c's level into the imagined next value), or
    "level_unread": the level on the channels the decoder does not read (`decoder_channels`) and the residual on
    those it reads, for a z-set level beside a clock (inventory's demand and calendar: as a level, the calendar's
    one-day step is lost in the decoder's least variance, `decoder_min_logvar`, about a day of noise)."""

    decoder_channels: tuple[int, ...] | None = None
    """The channels of c_t-1 the decoder reads: None all of them (the paper's p_theta(c_t | c_t-1, z)); () none, a
    decoder over the step given z alone, for a process whose steps do not depend on where it is (the cheetah goal's
    jumps); e.g. (2, 3) the lost-sales cycle position but not the last sales. Relabelling asks the decoder for a
    test pattern's dynamics from a *training* c; a decoder that reads c_t-1 can take the pattern from c's level (a
    goal far behind the start has been jumping backwards; yesterday's sales tell today's level) and ignore the
    belief, so the belief need not carry the pattern either (docs/results/cheetah.md section 3, docs/results/lost-sales.md section 7)."""

    def __post_init__(self):
        for name in ("situation_dim", "latent_dim", "hidden", "batch_size", "reconstruction_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"VAEConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.min_logvar < self.max_logvar or not self.decoder_min_logvar < self.decoder_max_logvar:
            raise ValueError("VAEConfig: each min_logvar must be below its max_logvar")
        if self.lr <= 0 or self.kl_weight < 0 or self.free_bits < 0:
            raise ValueError("VAEConfig: lr must be > 0, kl_weight and free_bits >= 0")
        if self.window is not None and self.window < 2:
            raise ValueError(f"VAEConfig.window must be >= 2 (one transition), got {self.window}")
        if self.decoder not in DECODERS:
            raise ValueError(f"VAEConfig.decoder must be one of {DECODERS}, got {self.decoder!r}")
        if int(self.mixture_components) < 1:
            raise ValueError(f"VAEConfig.mixture_components must be >= 1, got {self.mixture_components}")
        if self.decoder_target not in DECODER_TARGETS:
            raise ValueError(f"VAEConfig.decoder_target must be one of {DECODER_TARGETS}, got {self.decoder_target!r}")
        if self.decoder_target == "level_unread" and self.decoder_channels is None:
            raise ValueError("VAEConfig.decoder_target 'level_unread' needs decoder_channels (the channels read, "
                             "whose step is the residual)")
        if self.decoder_channels is not None:
            self.decoder_channels = tuple(int(i) for i in self.decoder_channels)
            if len(set(self.decoder_channels)) != len(self.decoder_channels) or \
                    not all(0 <= i < self.situation_dim for i in self.decoder_channels):
                raise ValueError(f"VAEConfig.decoder_channels must be distinct channels of 0..{self.situation_dim - 1}, "
                                 f"got {self.decoder_channels}")

    def decoder_mask(self) -> torch.Tensor | None:
        """(dc,) 1 on the channels of c_t-1 the decoder reads, 0 elsewhere; None: it reads all."""
        if self.decoder_channels is None:
            return None
        mask = torch.zeros(self.situation_dim)
        mask[list(self.decoder_channels)] = 1.0
        return mask

    def level_mask(self) -> torch.Tensor:
        """(dc,) 1 on the channels whose decoder target is the level, 0 where it is the residual."""
        if self.decoder_target == "level":
            return torch.ones(self.situation_dim)
        if self.decoder_target == "level_unread":
            return 1.0 - self.decoder_mask()
        return torch.zeros(self.situation_dim)

    @property
    def decoder_outputs(self) -> int:
        """Width of the decoder network's last layer: (mean, raw log-variance) per channel for the
        Gaussian; (logit, mean per channel, raw log-variance per channel) per component for the mixture."""
        dc = self.situation_dim
        return 2 * dc if self.decoder == "gaussian" else self.mixture_components * (1 + 2 * dc)


def soft_clamp(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Smooth clamp into [lo, hi] (softplus edges, as in PETS): near-identity well inside, so the
    network's raw output keeps its gradient there, while exp(logvar) can neither vanish nor blow up."""
    x = hi - F.softplus(hi - x)
    return lo + F.softplus(x - lo)


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """-log N(x; mean, diag(exp(logvar))), summed over the last axis."""
    return 0.5 * (logvar + (x - mean) ** 2 * torch.exp(-logvar) + math.log(2 * math.pi)).sum(-1)


def mixture_nll(x: torch.Tensor, log_weights: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """-log sum_k w_k N(x; mean_k, diag(exp(logvar_k))) for x (..., d), log-weights (..., K) (normalised:
    logsumexp over K is 0) and component means and log-variances (..., K, d)."""
    return -torch.logsumexp(log_weights - gaussian_nll(x.unsqueeze(-2), mean, logvar), dim=-1)


def mixture_moments(log_weights: torch.Tensor, mean: torch.Tensor,
                    logvar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and log-variance per channel of a diagonal mixture ((..., K), (..., K, d) -> (..., d) each):
    sum_k w_k mu_k and log(sum_k w_k (var_k + mu_k^2) - mean^2), the variance written as
    sum_k w_k var_k + sum_k w_k (mu_k - mean)^2 so it cannot go negative by cancellation."""
    w = torch.exp(log_weights).unsqueeze(-1)
    m = (w * mean).sum(-2)
    var = (w * (torch.exp(logvar) + (mean - m.unsqueeze(-2)) ** 2)).sum(-2)
    return m, torch.log(var)


def kl_to_standard_normal(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, diag(exp(logvar))) || N(0, I)), summed over the last axis."""
    return 0.5 * (torch.exp(logvar) + mean ** 2 - 1.0 - logvar).sum(-1)


def belief_vector(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """The policy's belief input b = (mean, variance), detached: the RL loss never trains the encoder."""
    return torch.cat([mean, torch.exp(logvar)], dim=-1).detach()


def _normal(shape: tuple[int, ...], generator: Generator, like: torch.Tensor) -> torch.Tensor:
    """Standard normal noise from a numpy or torch generator (None: torch's global generator)."""
    if isinstance(generator, np.random.Generator):
        return torch.as_tensor(generator.standard_normal(shape), dtype=like.dtype, device=like.device)
    return torch.randn(shape, generator=generator, dtype=like.dtype, device=like.device)


def _uniform(shape: tuple[int, ...], generator: Generator, like: torch.Tensor) -> torch.Tensor:
    """U[0, 1) noise from a numpy or torch generator (None: torch's global generator)."""
    if isinstance(generator, np.random.Generator):
        return torch.as_tensor(generator.random(shape), dtype=like.dtype, device=like.device)
    return torch.rand(shape, generator=generator, dtype=like.dtype, device=like.device)


def _integers(low: int, high: int, size: int, generator: Generator) -> torch.Tensor:
    """Integers in [low, high) from a numpy or torch generator."""
    if isinstance(generator, np.random.Generator):
        return torch.as_tensor(generator.integers(low, high, size=size), dtype=torch.long)
    return torch.randint(low, high, (size,), generator=generator)


class ContextVAE(nn.Module):
    """GRU encoder q_phi(z | c_1:t) and a Gaussian or mixture residual decoder p_theta(c_t | c_t-1, z)."""

    def __init__(self, config: VAEConfig, seed: int = 0):
        super().__init__()
        self.config = config
        dc, dz, h = config.situation_dim, config.latent_dim, config.hidden
        with torch.random.fork_rng(devices=[]):  # seeded init without touching the global generator
            torch.manual_seed(seed)
            self.gru = nn.GRU(2 * dc + 1, h, batch_first=True)
            self.head = nn.Linear(h, 2 * dz)
            self.decoder = nn.Sequential(nn.Linear(dc + dz, h), nn.ReLU(), nn.Linear(h, h), nn.ReLU(),
                                         nn.Linear(h, config.decoder_outputs))
        ones, zeros = torch.ones(dc), torch.zeros(dc)
        self._decoder_mask = config.decoder_mask()  # not a buffer: the config says it, checkpoints keep their keys
        self.register_buffer("c_mean", zeros.clone())
        self.register_buffer("c_std", ones.clone())
        self.register_buffer("delta_mean", zeros.clone())
        self.register_buffer("delta_std", ones.clone())
        self.register_buffer("normalizer_fitted", torch.zeros((), dtype=torch.bool))

    # -- sizes -------------------------------------------------------------------------------
    @property
    def belief_dim(self) -> int:
        """Entries of `belief_vector`: mean and variance of z."""
        return 2 * self.config.latent_dim

    @property
    def state_dim(self) -> int:
        """Width of the streaming state: GRU hidden, previous raw situation, and a has-previous flag."""
        return self.config.hidden + self.config.situation_dim + 1

    belief_vector = staticmethod(belief_vector)

    # -- input checking and normalisation ----------------------------------------------------
    def _as_situations(self, c: Any, ndim: int, name: str) -> torch.Tensor:
        """A float32 tensor on the model's device with `ndim` axes, last = situation_dim, all finite."""
        t = torch.as_tensor(np.asarray(c) if not isinstance(c, torch.Tensor) else c)
        t = t.to(device=self.c_mean.device, dtype=torch.float32)
        dc = self.config.situation_dim
        if t.ndim != ndim or t.shape[-1] != dc or t.numel() == 0:
            raise ValueError(f"{name} must have {ndim} axes with last axis situation_dim={dc}, got shape "
                             f"{tuple(t.shape)}")
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} contains NaN or infinite values")
        return t

    @torch.no_grad()
    def fit_normalizer(self, sequences: Any) -> None:
        """Fit the situation and residual scales from raw sequences (M, T, dc) or (T, dc), T >= 2."""
        c = sequences if isinstance(sequences, torch.Tensor) else torch.tensor(np.asarray(sequences, dtype=np.float32))
        c = self._as_situations(c[None] if c.ndim == 2 else c, 3, "sequences")
        if c.shape[1] < 2:
            raise ValueError(f"sequences must be (M, T, dc) or (T, dc) with T >= 2, got {tuple(c.shape)}")
        flat, deltas = c.reshape(-1, c.shape[-1]), (c[:, 1:] - c[:, :-1]).reshape(-1, c.shape[-1])
        self.c_mean.copy_(flat.mean(0))
        self.c_std.copy_(_safe_std(flat))
        self.delta_mean.copy_(deltas.mean(0))
        self.delta_std.copy_(_safe_std(deltas))
        self.normalizer_fitted.fill_(True)

    def _features(self, c: torch.Tensor, c_prev: torch.Tensor, has_prev: torch.Tensor) -> torch.Tensor:
        return encoder_features(c, c_prev, has_prev, *self.normalizer())

    def _belief_head(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return belief_from_head(self.config, self.head(h))

    # -- encoder -----------------------------------------------------------------------------
    def beliefs(self, c_seq: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Beliefs after each step of raw sequences (B, T, dc): mean and log-variance, each (B, T, dz)."""
        c = self._as_situations(c_seq, 3, "c_seq")
        c_prev = torch.cat([c[:, :1], c[:, :-1]], dim=1)
        has_prev = torch.ones_like(c[..., :1])
        has_prev[:, 0] = 0.0
        out, _ = self.gru(self._features(c, c_prev, has_prev))
        return self._belief_head(out)

    def initial_hidden(self, batch: int) -> torch.Tensor:
        """The streaming state before any situation (an episode start): zeros of (batch, state_dim)."""
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        return torch.zeros(batch, self.state_dim, device=self.c_mean.device)

    def step(self, c_t: Any, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One new raw situation per stream (B, dc) with state h (B, state_dim) -> mean, logvar, next state."""
        c = self._as_situations(c_t, 2, "c_t")
        hidden, dc = self.config.hidden, self.config.situation_dim
        if not isinstance(h, torch.Tensor) or tuple(h.shape) != (c.shape[0], self.state_dim):
            raise ValueError(f"h must be a tensor of shape ({c.shape[0]}, {self.state_dim}) "
                             f"(see initial_hidden), got {tuple(getattr(h, 'shape', ()))}")
        h = h.to(device=c.device, dtype=torch.float32)
        gru_h, c_prev, has_prev = h[:, :hidden], h[:, hidden:hidden + dc], h[:, hidden + dc:]
        out, gru_next = self.gru(self._features(c, c_prev, has_prev)[:, None], gru_h[None].contiguous())
        mean, logvar = self._belief_head(out[:, 0])
        return mean, logvar, torch.cat([gru_next[0], c, torch.ones_like(has_prev)], dim=-1)

    # -- decoder -----------------------------------------------------------------------------
    def _decode_normalised(self, c_prev: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Gaussian decoder: mean and log-variance of the normalised residual (c_t - c_t-1 - delta_mean) / delta_std."""
        return gaussian_from_decoder(self.config, self.decoder(decoder_input(c_prev, z, self.c_mean, self.c_std,
                                                                           self._decoder_mask)))

    def _mixture_normalised(self, c_prev: torch.Tensor,
                            z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The decoder as a mixture of the normalised residual: log-weights (B, K), component means and
        log-variances (B, K, dc). The Gaussian decoder is the case K = 1 (log-weight 0)."""
        if self.config.decoder == "gaussian":
            mean, logvar = self._decode_normalised(c_prev, z)
            return torch.zeros_like(mean[:, :1]), mean[:, None], logvar[:, None]
        return mixture_from_decoder(self.config, self.decoder(decoder_input(c_prev, z, self.c_mean, self.c_std,
                                                                           self._decoder_mask)))

    def _as_latent(self, z: Any, batch: int) -> torch.Tensor:
        t = torch.as_tensor(np.asarray(z) if not isinstance(z, torch.Tensor) else z)
        t = t.to(device=self.c_mean.device, dtype=torch.float32)
        if tuple(t.shape) != (batch, self.config.latent_dim) or not torch.isfinite(t).all():
            raise ValueError(f"z must be finite with shape ({batch}, {self.config.latent_dim}), "
                             f"got {tuple(t.shape)}")
        return t

    def decode(self, c_prev: Any, z: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """p_theta(c_t | c_t-1, z) in raw units: mean and log-variance of c_t, each (B, dc).

        For the mixture decoder these are the mixture's own moments (its mean, and per channel its
        variance: within- plus between-component); `decode_mixture` gives the components."""
        c = self._as_situations(c_prev, 2, "c_prev")
        z = self._as_latent(z, c.shape[0])
        if self.config.decoder == "gaussian":
            mean, logvar = self._decode_normalised(c, z)
        else:
            mean, logvar = mixture_moments(*self._mixture_normalised(c, z))
        base, scale = self._target_frame(c)
        return base + scale * mean, logvar + 2.0 * torch.log(scale)

    def decode_mixture(self, c_prev: Any, z: Any) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """p_theta(c_t | c_t-1, z) in raw units as a mixture: log-weights (B, K) and the components' means
        and log-variances of c_t (B, K, dc). K = 1 with log-weight 0 for the Gaussian decoder."""
        c = self._as_situations(c_prev, 2, "c_prev")
        log_w, mean, logvar = self._mixture_normalised(c, self._as_latent(z, c.shape[0]))
        base, scale = self._target_frame(c)
        return log_w, base[:, None] + scale * mean, logvar + 2.0 * torch.log(scale)

    def _target_frame(self, c_prev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(offset, scale) that map the decoder's normalised target back to a raw c_t: c_t-1 + delta_mean and
        delta_std for the residual, c_mean and c_std for the level (`VAEConfig.decoder_target`)."""
        if self.config.decoder_target == "level":
            return self.c_mean.expand_as(c_prev), self.c_std
        if self.config.decoder_target == "level_unread":
            lm = self.config.level_mask().to(c_prev)
            return (lm * self.c_mean + (1 - lm) * (c_prev + self.delta_mean),
                    lm * self.c_std + (1 - lm) * self.delta_std)
        return c_prev + self.delta_mean, self.delta_std

    def sample_next(self, c: Any, z: Any, generator: Generator = None) -> torch.Tensor:
        """c~ ~ p_theta(. | c, z) in raw units (B, dc); numpy or torch generator for the noise.

        Mixture: the Gaussian noise (B, dc) is drawn first, as for the Gaussian decoder, then one uniform
        per row picks the component by its cumulative weight; the sample is that component's mean plus
        its standard deviation times the noise. So K = 1 draws exactly what the Gaussian decoder draws."""
        if self.config.decoder == "gaussian":
            mean, logvar = self.decode(c, z)
            return mean + torch.exp(0.5 * logvar) * _normal(tuple(mean.shape), generator, mean)
        log_w, mean, logvar = self.decode_mixture(c, z)
        eps = _normal((mean.shape[0], mean.shape[2]), generator, mean)
        u = _uniform((mean.shape[0], 1), generator, mean)
        k = (torch.cumsum(torch.exp(log_w), dim=-1)[:, :-1] <= u).sum(-1)  # first k with cumsum_k > u
        rows = torch.arange(mean.shape[0], device=mean.device)
        return mean[rows, k] + torch.exp(0.5 * logvar[rows, k]) * eps

    # -- training objective ------------------------------------------------------------------
    def loss(self, c_seq: Any, generator: Generator = None) -> tuple[torch.Tensor, dict[str, float]]:
        """Eq. 2 averaged over a batch of raw sequences (B, T, dc), T >= 2: (loss, {loss, nll, kl})."""
        c = self._as_situations(c_seq, 3, "c_seq")
        t, tau, eps = loss_draws(c.shape[0], c.shape[1], self.config.latent_dim, generator, c,
                                 self.config.reconstruction_steps)
        total, nll, kl = seed_loss(self.config, [p[None] for p in self.parameters()],
                                   [b[None] for b in self.normalizer()], c[None], t[None], tau[None], eps[None])
        return total[0], {"loss": float(total[0].detach()), "nll": float(nll[0].detach()), "kl": float(kl[0].detach())}

    def normalizer(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The fitted scales: c_mean, c_std, delta_mean, delta_std (each (dc,))."""
        return self.c_mean, self.c_std, self.delta_mean, self.delta_std


def encoder_features(c: torch.Tensor, c_prev: torch.Tensor, has_prev: torch.Tensor, c_mean: torch.Tensor,
                     c_std: torch.Tensor, delta_mean: torch.Tensor, delta_std: torch.Tensor) -> torch.Tensor:
    """Encoder input per step: normalised c_t, normalised residual (0 without a previous c), flag. One
    definition for streaming, batch inference and the (seed-batched) loss."""
    delta = (c - c_prev - delta_mean) / delta_std * has_prev
    return torch.cat([(c - c_mean) / c_std, delta, has_prev], dim=-1)


def belief_from_head(config: VAEConfig, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The belief head's output (..., 2 dz) as mean and soft-clamped log-variance."""
    mean, raw = out.chunk(2, dim=-1)
    return mean, soft_clamp(raw, config.min_logvar, config.max_logvar)


def decoder_input(c_prev: torch.Tensor, z: torch.Tensor, c_mean: torch.Tensor, c_std: torch.Tensor,
                  mask: torch.Tensor | None = None) -> torch.Tensor:
    """The decoder network's input: normalised c_t-1 (0 on the channels `mask` hides, so the network's shape is
    the same whatever it reads; `VAEConfig.decoder_mask`) and z."""
    c_in = (c_prev - c_mean) / c_std
    return torch.cat([c_in if mask is None else c_in * mask.to(c_in), z], dim=-1)


def gaussian_from_decoder(config: VAEConfig, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian decoder network's output (..., 2 dc): mean and log-variance of the normalised residual."""
    mean, raw = out.chunk(2, dim=-1)
    return mean, soft_clamp(raw, config.decoder_min_logvar, config.decoder_max_logvar)


def mixture_from_decoder(config: VAEConfig,
                         out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The mixture decoder network's output (..., K (1 + 2 dc)): log-weights (..., K), component means and
    log-variances (..., K, dc) of the normalised residual."""
    k, dc = config.mixture_components, config.situation_dim
    logits, mean, raw = out.split([k, k * dc, k * dc], dim=-1)
    logvar = soft_clamp(raw, config.decoder_min_logvar, config.decoder_max_logvar)
    lead = out.shape[:-1]
    return torch.log_softmax(logits, dim=-1), mean.reshape(*lead, k, dc), logvar.reshape(*lead, k, dc)


def loss_draws(batch: int, length: int, latent_dim: int, generator: Generator,
               like: torch.Tensor, steps: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The random numbers of one eq. 2 minibatch, in the order they are drawn: the belief step t in
    [0, T) (the belief after c_1..c_t+1), the reconstruction steps tau in [1, T) (c_tau from c_tau-1; (B,) for
    one step per sequence, (B, steps) for more) and the reparametrisation noise (B, latent_dim)."""
    if length < 2:
        raise ValueError(f"c_seq needs T >= 2 steps (one transition) for the loss, got T={length}")
    t = _integers(0, length, batch, generator).to(like.device)
    tau = _integers(1, length, batch * steps, generator).to(like.device)
    return t, tau if steps == 1 else tau.reshape(batch, steps), _normal((batch, latent_dim), generator, like)


def seed_loss(config: VAEConfig, params: list[torch.Tensor], normalizer: list[torch.Tensor], c: torch.Tensor,
              t: torch.Tensor, tau: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. 2 for S VAEs at once: `ContextVAE.parameters()` of each stacked on a leading seed axis (a solo
    model passes views with S = 1), its normaliser buffers (S, dc) each, raw sequences c (S, B, T, dc) and
    the draws of `loss_draws` (S, B) / (S, B, latent_dim), tau (S, B, K) for K reconstruction steps per sequence
    (their NLL averaged). Returns per seed the mean loss, NLL and KL (S,).

    The encoder runs each sequence only to its belief step (`seed_gru.gru_at_steps`), the decoder only at
    its reconstruction step, so the cost is what eq. 2 reads."""
    from cogol_ros.learn.seed_gru import gru_at_steps

    w_ih, w_hh, b_ih, b_hh, head_w, head_b, *dec = params
    c_mean, c_std, d_mean, d_std = (x[:, None, :] for x in normalizer)       # (S, 1, dc)
    s, b = c.shape[0], c.shape[1]
    c_prev = torch.cat([c[:, :, :1], c[:, :, :-1]], dim=2)
    has_prev = torch.ones_like(c[..., :1])
    has_prev[:, :, 0] = 0.0
    feats = encoder_features(c, c_prev, has_prev, *(x[:, None] for x in (c_mean, c_std, d_mean, d_std)))
    h = gru_at_steps(feats, t, w_ih, w_hh, b_ih, b_hh)
    mean, logvar = belief_from_head(config, torch.baddbmm(head_b[:, None], h, head_w.transpose(1, 2)))
    z = mean + torch.exp(0.5 * logvar) * eps
    tau = tau.reshape(s, b, -1)
    k = tau.shape[2]
    seeds, rows = torch.arange(s, device=c.device)[:, None, None], torch.arange(b, device=c.device)[None, :, None]
    cur = c[seeds, rows, tau].reshape(s, b * k, -1)                          # (S, B K, dc)
    prev = c[seeds, rows, tau - 1].reshape(s, b * k, -1)
    target = decoder_target(config, cur, prev, c_mean, c_std, d_mean, d_std)
    out = decoder_input(prev, z if k == 1 else z.repeat_interleave(k, dim=1), c_mean, c_std, config.decoder_mask())
    for i in range(0, len(dec), 2):
        out = torch.baddbmm(dec[i + 1][:, None], out, dec[i].transpose(1, 2))
        if i + 2 < len(dec):
            out = torch.relu(out)
    if config.decoder == "gaussian":
        nll = gaussian_nll(target, *gaussian_from_decoder(config, out))
    else:
        nll = mixture_nll(target, *mixture_from_decoder(config, out))
    nll = nll.reshape(s, b, k).mean(2)
    kl = kl_to_standard_normal(mean, logvar)
    penalised = torch.clamp(kl, min=config.free_bits) if config.free_bits > 0 else kl
    return (nll + config.kl_weight * penalised).mean(1), nll.mean(1), kl.mean(1)


def decoder_target(config: VAEConfig, cur: torch.Tensor, prev: torch.Tensor, c_mean: torch.Tensor, c_std: torch.Tensor,
                   d_mean: torch.Tensor, d_std: torch.Tensor) -> torch.Tensor:
    """The normalised value the decoder's distribution is over (`VAEConfig.decoder_target`), per channel."""
    level, step = (cur - c_mean) / c_std, (cur - prev - d_mean) / d_std
    if config.decoder_target == "level":
        return level
    if config.decoder_target == "level_unread":
        lm = config.level_mask().to(cur)
        return lm * level + (1 - lm) * step
    return step


def check_sequences(sequences: Any, situation_dim: int) -> np.ndarray:
    """Training sequences as float32 (M, T, dc), M >= 1, T >= 2, all finite; a clear error otherwise."""
    seqs = np.asarray(sequences, dtype=np.float32)
    if seqs.ndim != 3 or seqs.shape[0] < 1 or seqs.shape[1] < 2 or seqs.shape[2] != situation_dim:
        raise ValueError(f"sequences must be (M, T, {situation_dim}) with M >= 1 and T >= 2, got {seqs.shape}")
    if not np.all(np.isfinite(seqs)):
        raise ValueError("sequences contain NaN or infinite values")
    return seqs


def _safe_std(x: torch.Tensor) -> torch.Tensor:
    """Per-channel std; a (near-)constant channel gets scale 1 so it is centred but not blown up."""
    std = x.std(0, unbiased=False)
    return torch.where(std > 1e-6 * (1.0 + x.mean(0).abs()), std, torch.ones_like(std))


class VAETrainer:
    """Adam on the eq. 2 loss for the context VAEs of a run's seeds (one `ContextVAE` per seed, one config)
    as one model; a single VAE is S = 1.

    The VAEs' parameters are stacked on a leading seed axis and eq. 2 runs for all of them in one pass
    (`seed_loss`: the encoder GRU as one batched recursion, heads and decoders as batched matmuls), with one
    fused Adam (Adam is per parameter, so one Adam over stacked parameters is S Adams) and each seed's
    gradient clipped by its own norm. Every random number comes from the seed's own numpy generator, in the
    order a one-VAE run draws it (the minibatch, then `loss_draws`), so a seed trained with others equals
    the seed trained alone up to the rounding of the bigger sums (tests/test_batched_vae.py states the tolerance).
    The `ContextVAE`s stay the record (the streaming belief and the relabelling read them): each update
    starts from their parameters and writes the new ones back.
    """

    def __init__(self, models: ContextVAE | Sequence[ContextVAE]):
        self.models = [models] if isinstance(models, ContextVAE) else list(models)
        if not self.models:
            raise ValueError("VAETrainer: needs at least one VAE")
        self.config = self.models[0].config
        if any(m.config != self.config for m in self.models[1:]):
            raise ValueError("VAETrainer: the VAEs must share their config")
        self._members = list(zip(*(list(m.parameters()) for m in self.models)))  # per parameter: the seeds' own
        self.params = [nn.Parameter(torch.stack([p.detach() for p in ps])) for ps in self._members]
        names = [n for n, _ in self.models[0].named_parameters()]
        self._slots = [SeedSlot(n, p, tuple(ps[0].shape)) for n, p, ps in zip(names, self.params, self._members)]
        self.optimizer = torch.optim.Adam(self.params, lr=self.config.lr, fused=True)
        self.num_updates = 0

    def _minibatch(self, seqs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """batch_size sequences (without replacement when there are enough), optionally random windows."""
        m, length = seqs.shape[0], seqs.shape[1]
        idx = rng.choice(m, size=self.config.batch_size, replace=m < self.config.batch_size)
        window = self.config.window
        if window is None or window >= length:
            return seqs[idx]
        start = rng.integers(0, length - window + 1, size=len(idx))
        return seqs[idx[:, None], start[:, None] + np.arange(window)]

    def update(self, sequences: np.ndarray, num_steps: int, rng: np.random.Generator) -> dict[str, float]:
        """`update_seeds` of a trainer of one VAE: its sequences, its generator, its stats."""
        if len(self.models) != 1:
            raise ValueError(f"VAETrainer.update trains one VAE; this one has {len(self.models)} (update_seeds)")
        return self.update_seeds([sequences], num_steps, [rng])[0]

    def update_seeds(self, pools: Sequence[np.ndarray], num_steps: int,
                     rngs: Sequence[np.random.Generator]) -> list[dict[str, float]]:
        """`num_steps` optimiser steps of every seed on its own raw sequences `pools[s]` (M, T, dc) with its
        own generator; returns each seed's mean loss, nll and kl over the steps.

        Fits a VAE's normaliser on the first data it sees if it was not fitted before; later calls keep
        it, so what the networks see does not drift as new sequences arrive.
        """
        if len(pools) != len(self.models) or len(rngs) != len(self.models):
            raise ValueError(f"VAETrainer.update_seeds: one pool and one generator per VAE ({len(self.models)})")
        seqs = [check_sequences(p, self.config.situation_dim) for p in pools]
        if num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {num_steps}")
        for m, sq in zip(self.models, seqs):
            if not bool(m.normalizer_fitted):
                m.fit_normalizer(sq)
        normalizer = [torch.stack(b) for b in zip(*(m.normalizer() for m in self.models))]
        self._copy(to_models=False)
        totals = np.zeros((len(self.models), 3))
        for _ in range(num_steps):
            batch, draws = [], []
            for sq, rng in zip(seqs, rngs):
                mb = self._minibatch(sq, rng)
                batch.append(mb)
                draws.append(loss_draws(mb.shape[0], mb.shape[1], self.config.latent_dim, rng, normalizer[0],
                                        self.config.reconstruction_steps))
            t, tau, eps = (torch.stack(d) for d in zip(*draws))
            c = torch.from_numpy(np.stack(batch))
            loss, nll, kl = seed_loss(self.config, self.params, normalizer, c, t, tau, eps)
            self.optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            if self.config.max_grad_norm is not None:
                self._clip(self.config.max_grad_norm)
            self.optimizer.step()
            totals += torch.stack([loss, nll, kl], 1).detach().numpy() / num_steps
        self._copy(to_models=True)
        self.num_updates += num_steps
        return [{"loss": float(a), "nll": float(b), "kl": float(k)} for a, b, k in totals]

    @torch.no_grad()
    def _copy(self, to_models: bool) -> None:
        """The stacked parameters from the VAEs' (before an update) or back into them (after it)."""
        for p, ms in zip(self.params, self._members):
            if to_models:
                for s, m in enumerate(ms):
                    m.copy_(p[s])
            else:
                p.copy_(torch.stack(ms))

    @torch.no_grad()
    def _clip(self, max_norm: float) -> None:
        """`nn.utils.clip_grad_norm_` per seed: each seed's gradients scaled by min(1, max_norm / (its
        total norm + 1e-6))."""
        grads = [p.grad for p in self.params]
        norms = torch.stack([g.reshape(g.shape[0], -1).norm(dim=1) for g in grads], 1).norm(dim=1)
        coef = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
        for g in grads:
            g.mul_(coef.view(-1, *([1] * (g.ndim - 1))))

    def state_dicts(self) -> list[dict[str, torch.Tensor]]:
        """Per VAE, as one VAE's own trainer would hold it: the model's weights and buffers ("model.*"),
        Adam's moments ("optim.*") and the update count; what a resumed run needs to continue exactly."""
        out = []
        for s, model in enumerate(self.models):
            d = {f"model.{k}": v.detach().clone().contiguous() for k, v in model.state_dict().items()}
            d.update(seed_adam_state(self.optimizer, self._slots, s))
            d["num_updates"] = torch.tensor(self.num_updates)
            out.append(d)
        return out

    def load_state_dicts(self, ds: Sequence[dict[str, torch.Tensor]]) -> None:
        """Restore from `state_dicts()`, one per VAE in order; the VAEs must be at the same update."""
        if len(ds) != len(self.models):
            raise ValueError(f"VAETrainer.load_state_dicts: {len(ds)} state dicts for {len(self.models)} VAEs")
        if len({int(d["num_updates"]) for d in ds}) != 1:
            raise ValueError("VAETrainer.load_state_dicts: the VAEs are at different updates")
        for model, d in zip(self.models, ds):
            model.load_state_dict({k[6:]: v for k, v in d.items() if k.startswith("model.")})
        self._copy(to_models=False)
        load_seed_adam_state(self.optimizer, self._slots, ds)
        self.num_updates = int(ds[0]["num_updates"])
