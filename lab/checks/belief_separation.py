"""Does the belief inform? Per latent dimension, how far apart the VAE's beliefs put the situation patterns,
and how the posterior variance evolves over t.

For each pattern z (training and test), `belief_traces` runs fresh sequences of the true process through the
encoder and keeps, per step t and latent d, the mean over sequences of the belief mean and of the posterior
variance, and the spread of the belief mean across sequences. `separation` reduces the full-sequence beliefs
per latent: the between-pattern over within-pattern variance of the belief means among the training patterns,
among the test patterns and over all of them (0: the latent ignores the pattern), the gap between the training
and the test patterns' average belief in units of the within-pattern spread, and the final posterior variance
(the prior's is 1: a latent whose variance stays near 1 for every pattern has collapsed to the prior).
A pure function of a VAE and sequences; the env's situation process draws them.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from cogol_ros.learn.vae import ContextVAE


@torch.no_grad()
def belief_traces(vae: ContextVAE, sequences: np.ndarray) -> dict[str, np.ndarray]:
    """Beliefs of sequences (M, T, dc) of one pattern over t: per (t, latent) the mean over sequences of the
    belief mean ("mean") and variance ("variance"), and the std over sequences of the belief mean ("spread");
    "final_means" (M, dz): each sequence's full-sequence belief mean."""
    was_training = vae.training
    vae.eval()
    try:
        mean, logvar = vae.beliefs(torch.tensor(np.asarray(sequences), dtype=torch.float32))
    finally:
        vae.train(was_training)
    mu, var = mean.numpy().astype(np.float64), logvar.exp().numpy().astype(np.float64)
    return {"mean": mu.mean(0), "variance": var.mean(0), "spread": mu.std(0), "final_means": mu[:, -1]}


def _ratio(groups: list[np.ndarray]) -> np.ndarray:
    """Per latent: variance of the group centroids over the mean within-group variance."""
    centroids = np.stack([g.mean(0) for g in groups])
    within = np.mean([g.var(0) for g in groups], axis=0)
    return centroids.var(0) / np.maximum(within, 1e-12)


def separation(traces: dict[str, dict[str, Any]], splits: dict[str, str]) -> dict[str, Any]:
    """Per latent, from `belief_traces` of each pattern (key -> traces) and each pattern's split ("train" or
    "test"): between/within ratios among the training patterns, the test patterns and all, the train-test gap
    over the within spread, and the final posterior variance per split (mean over its patterns)."""
    keys = list(traces)
    by = {s: [traces[k]["final_means"] for k in keys if splits[k] == s] for s in ("train", "test")}
    if min(len(v) for v in by.values()) < 1 or len(keys) < 2:
        raise ValueError("separation needs training and test patterns, two patterns at least")
    all_groups = by["train"] + by["test"]
    if min(len(g) for g in all_groups) < 2:
        raise ValueError("separation needs >= 2 sequences per pattern")
    within = np.sqrt(np.mean([g.var(0) for g in all_groups], axis=0))
    gap = np.abs(np.mean([g.mean(0) for g in by["train"]], 0) - np.mean([g.mean(0) for g in by["test"]], 0))
    out: dict[str, Any] = {
        "between_over_within_all": _ratio(all_groups).tolist(),
        "train_test_gap_over_spread": (gap / np.maximum(within, 1e-12)).tolist(),
        "final_variance": {s: np.mean([traces[k]["variance"][-1] for k in keys if splits[k] == s], 0).tolist()
                           for s in ("train", "test")}}
    for s in ("train", "test"):
        out[f"between_over_within_{s}"] = _ratio(by[s]).tolist() if len(by[s]) >= 2 else None
    return out


def belief_separation_of(vae: ContextVAE, env: str, per_z: int = 16, seed: int = 31_337,
                         env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """`belief_traces` of every training and test pattern of `env` (`per_z` fresh sequences each, of the
    env's episode length) and their `separation`; JSON-ready."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec

    env_kwargs = env_kwargs or {}
    spec = get_spec(env, **env_kwargs)
    traces, splits = {}, {}
    for split in ("train", "test"):
        for z in spec.z_set(split):
            key = ",".join(f"{v:g}" for v in z)
            seqs = data.generate(env, z[None], per_z, spec.episode_length, seed=seed, **env_kwargs).sequences
            traces[key], splits[key] = belief_traces(vae, seqs), split
    sep = separation(traces, splits)
    return {"env": env, "per_z": per_z, "splits": splits, "separation": sep,
            "traces": {k: {n: v.tolist() for n, v in tr.items() if n != "final_means"} for k, tr in traces.items()}}


def plot_belief_separation(result: dict[str, Any], path, title: str = "") -> None:
    """Per latent: the belief mean (with its spread over sequences) and the posterior variance against t, one
    line per pattern (solid: training, dashed: test)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = result["traces"]
    dz = len(next(iter(traces.values()))["mean"][0])
    fig, axes = plt.subplots(dz, 2, figsize=(11, 2.8 * dz), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (key, tr) in enumerate(traces.items()):
        mean, var, spread = (np.asarray(tr[n]) for n in ("mean", "variance", "spread"))
        t = np.arange(1, len(mean) + 1)
        style = "-" if result["splits"][key] == "train" else "--"
        colour = colours[i % len(colours)]
        for d in range(dz):
            ax = axes[d, 0]
            ax.plot(t, mean[:, d], style, color=colour, label=f"{result['splits'][key]} z=({key})")
            ax.fill_between(t, mean[:, d] - spread[:, d], mean[:, d] + spread[:, d], color=colour, alpha=0.1)
            axes[d, 1].semilogy(t, var[:, d], style, color=colour)
    sep = result["separation"]
    for d in range(dz):
        axes[d, 0].set(ylabel=f"latent {d}: belief mean", xlabel="t",
                       title=f"between/within: train {_fmt(sep['between_over_within_train'], d)}, test "
                             f"{_fmt(sep['between_over_within_test'], d)}, all {_fmt(sep['between_over_within_all'], d)}")
        axes[d, 1].set(ylabel="posterior variance", xlabel="t",
                       title=f"final variance: train {sep['final_variance']['train'][d]:.2f}, "
                             f"test {sep['final_variance']['test'][d]:.2f} (prior 1)")
    axes[0, 0].legend(fontsize=6, ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(values, d: int) -> str:
    return "-" if values is None else f"{values[d]:.2g}"


LOST_SALES_FAMILIES = {"poisson-10": ("poisson", (10.0,), None), "geometric-10": ("geometric", (10.0,), None),
                       "negative-binomial-10-k2": ("negative_binomial", (10.0,), 2.0),
                       "poisson-weekly-cycle": ("poisson", (6.0, 6.0, 8.0, 10.0, 12.0, 14.0, 14.0), None)}
"""Demand processes of the lost-sales benchmark (`cogol_ros.envs.demand_families`; TED's instances are Poisson and
geometric with mean 10), as inventory situations: one SKU's daily demand with the calendar."""


def lost_sales_sequences(name: str, num: int, length: int, seed: int) -> np.ndarray:
    """`num` inventory situation sequences (num, length, 3) of one `LOST_SALES_FAMILIES` process: its demand, and
    the calendar channels of a uniformly random start day (one cycle period a day)."""
    from cogol_ros.envs.demand_families import DemandModel
    from cogol_ros.envs.inventory import DAYS_PER_YEAR, calendar_channels

    family, means, dispersion = LOST_SALES_FAMILIES[name]
    rng = np.random.default_rng(seed)
    demand = DemandModel(family, means, dispersion).sample((num, length), rng).astype(np.float64)
    day = (rng.integers(DAYS_PER_YEAR, size=(num, 1)) + np.arange(length)) % DAYS_PER_YEAR
    return np.concatenate([demand[..., None], calendar_channels(day.ravel()).reshape(num, length, 2)], axis=-1)


def lost_sales_separation(vae: ContextVAE, per_z: int = 16, seed: int = 31_337) -> dict[str, Any]:
    """`belief_separation_of` with the inventory training patterns as "train" and the lost-sales families as
    "test": does a one-SKU inventory VAE tell those families apart (and from its training patterns)?"""
    from cogol_ros import data
    from cogol_ros.envs import get_spec

    spec = get_spec("inventory")
    if vae.config.situation_dim != spec.situation_dim:
        raise ValueError(f"lost_sales_separation: a one-SKU inventory VAE (situation_dim {spec.situation_dim}), "
                         f"got {vae.config.situation_dim}")
    traces, splits = {}, {}
    for z in spec.z_set("train"):
        key = ",".join(f"{v:g}" for v in z)
        seqs = data.generate("inventory", z[None], per_z, spec.episode_length, seed=seed).sequences
        traces[key], splits[key] = belief_traces(vae, seqs), "train"
    for k, name in enumerate(LOST_SALES_FAMILIES):
        traces[name] = belief_traces(vae, lost_sales_sequences(name, per_z, spec.episode_length, seed + k))
        splits[name] = "test"
    return {"env": "inventory", "per_z": per_z, "splits": splits, "separation": separation(traces, splits),
            "traces": {k: {n: v.tolist() for n, v in tr.items() if n != "final_means"} for k, tr in traces.items()}}
