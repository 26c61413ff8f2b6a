"""The decoder check: does p_theta(c' | c, z) imagine the situation process it was trained on?

Off-dynamics relabelling replaces every next situation by c~ ~ p_theta(. | c, z~); what the critic learns
about a test environment is only as right as those imagined steps. `decoder_check` measures them on
sequences of the true process: for every transition c_t -> c_t+1 of each sequence, with z the
full-sequence belief of that sequence (its mean, or a draw from it as relabelling does), it draws
imagined steps c~ - c_t and compares them with the true steps c_t+1 - c_t on the chosen channels:

- drift and spread: mean and std of the step;
- jumps (when a threshold is given): the share of steps above +jump (forward) and below -jump
  (backward), and their sum (the jump rate); a decoder that imagines a jump process as a Gaussian
  shows backward jumps where the truth has none;
- the whole step distribution: quantiles and the 1-Wasserstein distance between imagined and true steps;
- one-step prediction: RMSE of the decoder's mean against the true next value, of the last value (no
  model) against it, and the decoder's own standard deviation (calibrated when close to its RMSE);
- the NLL of the true steps under the decoder (per transition and channel, raw units, the channel's
  marginal; for the mixture decoder the marginal of channel j is the mixture of its 1-d components).

Channels are pooled (e.g. the demand of every SKU), so the figures are per transition and channel.
A pure function of the model and the sequences: no files, no env.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy.stats import wasserstein_distance

from cogol_ros.learn.vae import ContextVAE, mixture_nll

QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)


def _step_stats(step: np.ndarray, jump: float | None) -> dict[str, float]:
    out = {"mean_step": float(step.mean()), "step_std": float(step.std())}
    if jump is not None:
        fwd, bwd = float(np.mean(step > jump)), float(np.mean(step < -jump))
        out.update(forward_jumps=fwd, backward_jumps=bwd, jump_rate=fwd + bwd)
    return out


@torch.no_grad()
def decoder_check(vae: ContextVAE, sequences: Any, channels: Sequence[int] = (0,), jump: float | None = None,
                  seed: int = 0, samples: int = 1, sample_z: bool = False,
                  generator: torch.Generator | None = None) -> dict[str, Any]:
    """Imagined against true steps on raw sequences (M, T, dc), T >= 2; see the module docstring.

    `channels`: the situation channels compared (pooled); `jump`: threshold in raw units of those
    channels for the jump shares (None: none reported); `samples`: imagined steps per transition;
    `sample_z`: z drawn from each sequence's full-sequence belief (as `offdyn.relabel`) instead of its mean;
    `generator`: the noise's torch generator (to continue one stream over several calls), else one of `seed`.
    Keys: `imagined_X` and `true_X` for X in mean_step, step_std (and forward_jumps, backward_jumps,
    jump_rate with a threshold), `step_quantiles`, `step_wasserstein`, `rmse_decoder_mean`,
    `rmse_last_value`, `imagined_std`, `nll`, and what was checked (decoder, components, sizes).
    """
    raw = np.asarray(sequences, dtype=np.float64)
    seqs = raw.astype(np.float32)
    if seqs.ndim != 3 or seqs.shape[1] < 2 or seqs.shape[2] != vae.config.situation_dim:
        raise ValueError(f"sequences must be (M, T >= 2, {vae.config.situation_dim}), got {seqs.shape}")
    channels = [int(j) for j in channels]
    if not channels or any(not 0 <= j < seqs.shape[2] for j in channels):
        raise ValueError(f"channels must be indices in [0, {seqs.shape[2]}), got {channels}")
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    if jump is not None and not jump > 0:
        raise ValueError(f"jump must be > 0 (a threshold in raw units), got {jump}")
    gen = generator if generator is not None else torch.Generator().manual_seed(seed)
    was_training = vae.training
    vae.eval()
    try:
        c = torch.tensor(seqs)
        m, t = c.shape[0], c.shape[1] - 1
        mean, logvar = vae.beliefs(c)
        z = mean[:, -1]
        if sample_z:
            z = z + torch.exp(0.5 * logvar[:, -1]) * torch.randn(z.shape, generator=gen)
        prev = c[:, :-1].reshape(-1, c.shape[-1])
        z_rows = z[:, None].expand(-1, t, -1).reshape(m * t, -1)
        nxt = c[:, 1:].reshape(-1, c.shape[-1])
        pred_mean, pred_logvar = vae.decode(prev, z_rows)
        log_w, comp_mean, comp_logvar = vae.decode_mixture(prev, z_rows)
        imagined = torch.stack([vae.sample_next(prev, z_rows, generator=gen) - prev for _ in range(samples)])
    finally:
        vae.train(was_training)
    true_step = np.diff(raw[..., channels], axis=1).ravel()  # in the data's own precision
    im_step = imagined[..., channels].numpy().ravel()
    nll = torch.stack([mixture_nll(nxt[:, j:j + 1], log_w, comp_mean[..., j:j + 1], comp_logvar[..., j:j + 1])
                       for j in channels])
    true_next = nxt[:, channels].numpy()
    out: dict[str, Any] = {"decoder": vae.config.decoder,
                           "components": vae.config.mixture_components if vae.config.decoder == "mixture" else 1,
                           "channels": channels, "jump": jump, "num_sequences": int(m),
                           "num_transitions": int(m * t), "samples": samples, "sample_z": sample_z}
    for who, step in (("imagined", im_step), ("true", true_step)):
        out.update({f"{who}_{k}": v for k, v in _step_stats(step, jump).items()})
    out["step_quantiles"] = {f"{q:g}": {"imagined": float(np.quantile(im_step, q)),
                                        "true": float(np.quantile(true_step, q))} for q in QUANTILES}
    out["step_wasserstein"] = float(wasserstein_distance(im_step, true_step))
    out["rmse_decoder_mean"] = float(np.sqrt(np.mean((pred_mean[:, channels].numpy() - true_next) ** 2)))
    out["rmse_last_value"] = float(np.sqrt(np.mean((prev[:, channels].numpy() - true_next) ** 2)))
    out["imagined_std"] = float(np.exp(0.5 * pred_logvar[:, channels].numpy()).mean())
    out["nll"] = float(nll.mean())
    return out


@torch.no_grad()
def belief_separation(vae: ContextVAE, sequences: Any, labels: Any) -> dict[str, float]:
    """How well the full-sequence beliefs tell the patterns apart: the ratio of between-pattern to
    within-pattern variance of the belief means (summed over the latent dims; 0 when the belief ignores
    the pattern), the leave-one-out accuracy of the nearest pattern centroid (chance: 1 / patterns), and
    the mean KL of the belief to the prior N(0, I) in nats. `labels`: one pattern id (or z row) per sequence."""
    from cogol_ros.learn.vae import kl_to_standard_normal

    mean, logvar = vae.beliefs(torch.tensor(np.asarray(sequences, dtype=np.float32)))
    mu, lv = mean[:, -1].numpy().astype(np.float64), logvar[:, -1]
    labels = np.asarray(labels).reshape(len(mu), -1)
    groups = [np.flatnonzero((labels == row).all(1)) for row in np.unique(labels, axis=0)]
    if len(groups) < 2 or min(len(g) for g in groups) < 2:
        raise ValueError("belief_separation needs >= 2 patterns with >= 2 sequences each")
    centroids = np.stack([mu[g].mean(0) for g in groups])
    within = np.mean([((mu[g] - centroids[i]) ** 2).sum(1).mean() for i, g in enumerate(groups)])
    between = ((centroids - mu.mean(0)) ** 2).sum(1).mean()
    hits = 0
    for i, g in enumerate(groups):
        for n in g:
            loo = centroids.copy()
            loo[i] = (mu[g].sum(0) - mu[n]) / (len(g) - 1)
            hits += int(np.argmin(((loo - mu[n]) ** 2).sum(1)) == i)
    return {"between_over_within": float(between / max(within, 1e-12)), "nearest_centroid_accuracy": hits / len(mu),
            "chance": 1.0 / len(groups), "belief_kl": float(kl_to_standard_normal(mean[:, -1], lv).mean())}


def train_and_check(env: str, decoder: str = "gaussian", components: int = 3, kl_weight: float | None = None,
                    free_bits: float = 0.0, per_z: int = 16, pretrain_steps: int = 500, pool_steps: int = 1500,
                    check_per_z: int = 8,
                    jump: float | None = None, channels: Sequence[int] = (0,), seed: int = 0,
                    reconstruction_steps: int = 1, decoder_channels: Sequence[int] | None = None,
                    decoder_target: str = "residual", **env_kwargs) -> dict[str, Any]:
    """The VAE part of COGOL alone, then the decoder check on fresh train and test sequences.

    As the trainer does: pretrain on the offline test sequences (`per_z` per test pattern), then train
    on those together with the training patterns' sequences (`per_z` per training pattern; the trainer
    adds them episode by episode); no RL. VAEConfig defaults except `decoder`, `components`, `kl_weight`
    (None: VAEConfig's), `free_bits`, `reconstruction_steps`, `decoder_channels` and `decoder_target`. Returns
    {"train": check, "test": check, "config", "losses"}, each check with the `belief_separation` of its patterns.
    """
    from dataclasses import asdict

    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.vae import VAEConfig, VAETrainer

    spec = get_spec(env, **env_kwargs)
    cfg = VAEConfig(situation_dim=spec.situation_dim, free_bits=free_bits, decoder=decoder,
                    mixture_components=components, reconstruction_steps=reconstruction_steps,
                    decoder_channels=decoder_channels, decoder_target=decoder_target,
                    **({} if kl_weight is None else {"kl_weight": kl_weight}))
    vae = ContextVAE(cfg, seed=seed)
    trainer, rng = VAETrainer(vae), np.random.default_rng(seed)
    offline = data.generate(env, "test", per_z, seed=seed + 10_007, **env_kwargs).sequences
    train = data.generate(env, "train", per_z, seed=seed + 20_011, **env_kwargs).sequences
    losses = [trainer.update(offline, pretrain_steps, rng)]
    losses.append(trainer.update(np.concatenate([offline, train]), pool_steps, rng))
    out: dict[str, Any] = {"env": env, "config": asdict(cfg), "seed": seed, "losses": losses}
    for k, name in enumerate(("train", "test")):
        d = data.generate(env, name, check_per_z, seed=seed + 30_000 + k, **env_kwargs)
        out[name] = decoder_check(vae, d.sequences, channels=channels, jump=jump, seed=seed)
        out[name]["belief_separation"] = belief_separation(vae, d.sequences, d.z)
    return out


if __name__ == "__main__":
    import argparse
    import json

    p = argparse.ArgumentParser(description="Train the COGOL VAE alone with each decoder and print the decoder check.")
    p.add_argument("env")
    p.add_argument("--decoders", default="gaussian,mixture")
    p.add_argument("--components", type=int, default=3)
    p.add_argument("--kl-weight", type=float, default=None, help="default: VAEConfig's")
    p.add_argument("--free-bits", type=float, default=0.0)
    p.add_argument("--jump", type=float, default=None)
    p.add_argument("--channels", default="0")
    p.add_argument("--pretrain-steps", type=int, default=500)
    p.add_argument("--pool-steps", type=int, default=1500)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--reconstruction-steps", type=int, default=1)
    p.add_argument("--json", default=None)
    a = p.parse_args()
    torch.set_num_threads(1)
    res = {d: train_and_check(a.env, d, a.components, a.kl_weight, a.free_bits, pretrain_steps=a.pretrain_steps,
                              pool_steps=a.pool_steps, jump=a.jump, seed=a.seed,
                              reconstruction_steps=a.reconstruction_steps,
                              channels=[int(x) for x in a.channels.split(",")])
           for d in a.decoders.split(",")}
    text = json.dumps(res, separators=(",", ":"))
    if a.json:
        with open(a.json, "w") as f:
            f.write(text)
    print(text)
