"""What relabelled tuples get wrong: the imagined next situation c~ against the true test process.

Off-dynamics relabelling (`cogol_ros.learn.offdyn.relabel`) stores every training tuple again with the
belief b~ of a random offline test sequence and c~ ~ p_theta(. | c, z~), z~ ~ b~, where c is the *training*
tuple's situation. The ideal c~ is a draw of the test process itself from that c: p_z(c' | c) with z the
test sequence's true z. `relabel_check` measures both on the same c, per test z, in the env's own terms:

- tracking: the target speed (wrapped angle step over dt) imagined against the true z;
- cheetah-goal: the goal step's mean, its spread and the shares of forward and backward jumps;
- inventory: the next demand's conditional mean (the decoder's mean against the process's mean given c and
  z, as a relative bias and an RMSE), its spread, and the imagined calendar step.

The true process is sampled from the env's own situation process (`envs.situation_process`), so nothing is
assumed about its form. `train_vae` trains the VAE as the trainer does (`TrainConfig`'s schedule: pretrain on
the offline sequences, then `vae_updates_per_episode` updates on the pool after each round of `num_envs` new
training sequences) without any RL: the situation process does not depend on the agent, so this is the VAE a
run gets, up to its random draws.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from cogol_ros.learn.offdyn import TestBeliefs, full_sequence_beliefs, relabel
from cogol_ros.learn.vae import ContextVAE

JUMP = 0.2
"""Cheetah-goal: a goal step larger than this (m) in size is a jump (as the cheetah decoder check counts it)."""


def _summary(name: str, imagined: np.ndarray, true: np.ndarray) -> dict[str, float]:
    from scipy.stats import wasserstein_distance

    out = {f"imagined_{name}_mean": float(imagined.mean()), f"true_{name}_mean": float(true.mean()),
           f"imagined_{name}_std": float(imagined.std()), f"true_{name}_std": float(true.std()),
           f"{name}_wasserstein": float(wasserstein_distance(imagined, true))}
    if name == "step":
        for who, v in (("imagined", imagined), ("true", true)):
            out[f"{who}_forward_jumps"] = float(np.mean(v > JUMP))
            out[f"{who}_backward_jumps"] = float(np.mean(v < -JUMP))
    return out


@torch.no_grad()
def relabel_check(vae: ContextVAE, env: str, offline_sequences: np.ndarray, offline_z: np.ndarray,
                  situations: np.ndarray, seed: int = 0, env_kwargs: dict[str, Any] | None = None,
                  true_draws: int = 16) -> dict[str, dict[str, Any]]:
    """Per test z (a row of `offline_z`, one per offline sequence (M, T, dc)): relabel the tuples' situations
    `situations` (N, dc) as `offdyn.relabel` does, with the beliefs of that z's offline sequences only, and
    draw the true next situation of the same c under that z (`true_draws` draws per c for the conditional
    mean). Returns {z key: {quantity stats}}; keys are `imagined_X_mean`, `true_X_mean`, `_std`,
    `X_wasserstein` (and jump shares for the goal step; the conditional-mean error for demand)."""
    from cogol_ros.envs import get_spec, situation_process

    env_kwargs = env_kwargs or {}
    measure, levels = _quantities(env, env_kwargs)
    spec = get_spec(env, **env_kwargs)
    process = situation_process(env, **env_kwargs)
    situations = np.asarray(situations, dtype=np.float64)
    offline_z = np.asarray(offline_z, dtype=np.float64).reshape(len(offline_sequences), -1)
    if situations.ndim != 2 or situations.shape[1] != spec.situation_dim or len(situations) < 2:
        raise ValueError(f"situations must be (N >= 2, {spec.situation_dim}), got {situations.shape}")
    beliefs = full_sequence_beliefs(vae, np.asarray(offline_sequences, dtype=np.float32))
    gen, rng = torch.Generator().manual_seed(seed), np.random.default_rng(seed)
    out: dict[str, dict[str, Any]] = {}
    was_training = vae.training
    vae.eval()
    try:
        for zrow in np.unique(offline_z, axis=0):
            rows = np.flatnonzero((offline_z == zrow).all(1))
            mine = TestBeliefs(beliefs.mean[rows], beliefs.logvar[rows])
            _, c_tilde = relabel(vae, mine, situations.astype(np.float32), gen)
            z_all = np.repeat(zrow[None], len(situations), axis=0)
            true = np.stack([process.step(situations, z_all, rng) for _ in range(true_draws)])
            im_q = measure(situations, c_tilde, spec.dt)
            tr_q = measure(situations, true[0], spec.dt)
            key = ",".join(f"{v:g}" for v in zrow)
            res: dict[str, Any] = {"belief_mean": mine.mean.mean(0).tolist(),
                                   "belief_variance": mine.logvar.exp().mean(0).tolist()}
            for name in im_q:
                res.update(_summary(name, im_q[name], tr_q[name]))
            if levels:
                k = levels(spec)
                dec_mean = vae.decode(torch.tensor(situations, dtype=torch.float32),
                                      _belief_draws(mine, len(situations), gen))[0].numpy()[:, :k]
                cond = true[:, :, :k].mean(0)
                res["demand_conditional_bias"] = float(dec_mean.mean() / cond.mean() - 1.0)
                res["demand_conditional_rmse"] = float(np.sqrt(np.mean((dec_mean - cond) ** 2)))
                res["demand_last_value_rmse"] = float(np.sqrt(np.mean((situations[:, :k] - cond) ** 2)))
            out[key] = res
    finally:
        vae.train(was_training)
    return out


def _quantities(env: str, env_kwargs: dict[str, Any]):
    """(the env adapter's `transition_quantities`, its `level_channels`); ValueError for an env without them."""
    from cogol_ros.envs import adapter

    a = adapter(env, **env_kwargs)
    if a.transition_quantities is None:
        raise ValueError(f"relabel_check: env {env!r} ({env_kwargs}) names no transition quantities "
                         "(EnvAdapter.transition_quantities)")
    return a.transition_quantities, a.level_channels


def _belief_draws(beliefs: TestBeliefs, n: int, gen: torch.Generator) -> torch.Tensor:
    j = torch.randint(len(beliefs.mean), (n,), generator=gen)
    return beliefs.mean[j] + torch.exp(0.5 * beliefs.logvar[j]) * torch.randn(beliefs.mean[j].shape, generator=gen)


def train_vae(cfg, seed: int | None = None) -> dict[str, Any]:
    """The VAE a run of `cfg` (a `TrainConfig` of an algorithm with a VAE) trains, without RL: its offline
    data (`trainer.offline_sequences`) or, without offline data, the pretrain pool the trainer generates;
    then one round per `budget_episodes`: `num_envs` new training-z sequences, `vae_updates_per_episode`
    updates on the pool (offline first, training sequences capped at `max_vae_sequences`). Returns
    {"vae", "offline" (SituationData or None), "train_sequences", "losses", "updates"}."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.trainer import budget_episodes, offline_sequences
    from cogol_ros.learn.vae import VAEConfig, VAETrainer

    seed = cfg.seed if seed is None else int(seed)
    algo = cfg.algorithm
    if not algo.uses_vae:
        raise ValueError(f"train_vae: {cfg.algo} has no VAE")
    spec = get_spec(cfg.env, **cfg.env_kwargs)
    vcfg = cfg.vae or VAEConfig(situation_dim=spec.situation_dim)
    vae = ContextVAE(vcfg, seed=seed)
    trainer, rng = VAETrainer(vae), np.random.default_rng(seed)
    z_set = cfg.z_set or algo.z_set
    offline = offline_sequences(cfg, spec) if algo.offline_data else None
    if offline is not None:
        pretrain, train_seqs = offline.sequences, np.zeros((0, spec.episode_length, spec.situation_dim))
    else:
        pretrain = data.generate(cfg.env, z_set, cfg.num_offline_per_z, spec.episode_length, seed=seed + 20_011,
                                 **cfg.env_kwargs).sequences
        train_seqs = pretrain
    vae.fit_normalizer(torch.tensor(pretrain, dtype=torch.float32))
    losses = []
    if cfg.vae_pretrain_steps:
        losses.append(trainer.update(pretrain, cfg.vae_pretrain_steps, rng))
    stream = np.random.default_rng(seed + 77_777)
    z_rows = spec.z_set(z_set)
    for _ in range(budget_episodes(cfg)):
        z = z_rows[stream.integers(len(z_rows), size=cfg.num_envs)]
        new = data.generate(cfg.env, z, 1, spec.episode_length, seed=stream, **cfg.env_kwargs).sequences
        train_seqs = np.concatenate([train_seqs, new], axis=0)[-cfg.max_vae_sequences:]
        if cfg.vae_updates_per_episode:
            pool = train_seqs if offline is None else np.concatenate([offline.sequences, train_seqs])
            losses.append(trainer.update(pool, cfg.vae_updates_per_episode, rng))
    return {"vae": vae, "offline": offline, "train_sequences": train_seqs, "losses": losses,
            "updates": trainer.num_updates}


@torch.no_grad()
def offline_fit(vae: ContextVAE, env: str, sequences: np.ndarray, seed: int = 0,
                env_kwargs: dict[str, Any] | None = None) -> dict[str, float]:
    """How well the decoder imagines held-out offline sequences (M, T, dc) of the target deployment, from the
    situations alone (no z): per sequence, c~ ~ p_theta(. | c_t, z~) with z~ drawn from its own full-sequence
    belief (as relabelling draws it) against its realized c_t+1, compared in the env's quantity
    (its adapter's `transition_quantities`) by the 1-Wasserstein distance; the mean over sequences per quantity ("<q>_wasserstein")
    and, for a choice between VAE settings, "score": that of the env's first quantity (the target speed, the
    goal step, the demand; lower is better). This is what the protocols
    choose a VAE setting by, since the offline situations are the information COGOL is allowed."""
    from scipy.stats import wasserstein_distance

    from cogol_ros.envs import get_spec

    seqs = np.asarray(sequences, dtype=np.float64)
    env_kwargs = env_kwargs or {}
    measure, _ = _quantities(env, env_kwargs)
    spec = get_spec(env, **env_kwargs)
    if seqs.ndim != 3 or seqs.shape[1] < 2 or seqs.shape[2] != vae.config.situation_dim:
        raise ValueError(f"sequences must be (M, T >= 2, {vae.config.situation_dim}), got {seqs.shape}")
    gen = torch.Generator().manual_seed(seed)
    was_training = vae.training
    vae.eval()
    try:
        mean, logvar = vae.beliefs(torch.tensor(seqs, dtype=torch.float32))
        z = mean[:, -1] + torch.exp(0.5 * logvar[:, -1]) * torch.randn(mean[:, -1].shape, generator=gen)
        m, t = seqs.shape[0], seqs.shape[1] - 1
        prev = torch.tensor(seqs[:, :-1].reshape(m * t, -1), dtype=torch.float32)
        imagined = vae.sample_next(prev, z[:, None].expand(-1, t, -1).reshape(m * t, -1), generator=gen).numpy()
    finally:
        vae.train(was_training)
    prev_np, nxt = seqs[:, :-1].reshape(m * t, -1), seqs[:, 1:].reshape(m * t, -1)
    im_q, tr_q = measure(prev_np, imagined.astype(np.float64), spec.dt), measure(prev_np, nxt, spec.dt)
    out = {}
    for name in im_q:
        per = len(im_q[name]) // m  # quantities are per transition (and channel): m equal blocks
        a, b = im_q[name].reshape(m, per), tr_q[name].reshape(m, per)
        out[f"{name}_wasserstein"] = float(np.mean([wasserstein_distance(a[i], b[i]) for i in range(m)]))
    out["score"] = out[f"{next(iter(im_q))}_wasserstein"]
    return out


def relabel_check_of(policy_path: str, tuples: int = 2000, seed: int = 0) -> dict[str, dict[str, Any]] | None:
    """`relabel_check` of a trained policy's VAE: the test beliefs of the run's own offline sequences (as its
    config generates or names them; generated test sequences for a VAE trained without offline data) and
    `tuples` situations of fresh training-z sequences. None: the policy has no VAE."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.policy import Policy
    from cogol_ros.learn.trainer import TrainConfig, offline_sequences

    policy = Policy.load(policy_path)
    if policy.vae is None:
        return None
    cfg = TrainConfig.from_dict(policy.meta["config"])
    spec = get_spec(cfg.env, **cfg.env_kwargs)
    offline = (offline_sequences(cfg, spec) if cfg.algorithm.offline_data
               else data.generate(cfg.env, "test", cfg.num_offline_per_z, seed=cfg.seed + 10_007, **cfg.env_kwargs))
    train = data.generate(cfg.env, "train", 8, seed=seed + 50_021, **cfg.env_kwargs).sequences
    flat = train[:, :-1].reshape(-1, train.shape[-1])
    rng = np.random.default_rng(seed)
    situations = flat[rng.choice(len(flat), size=min(tuples, len(flat)), replace=False)]
    return relabel_check(policy.vae, cfg.env, offline.sequences, offline.z, situations, seed=seed,
                         env_kwargs=cfg.env_kwargs)
