"""`cogol reproduce belief`: Figure 3 of the paper, the context VAE of a COGOL checkpoint at work."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cogol_ros import ASSETS
from lab.reproduce.results import write_result


@dataclass
class BeliefExperiment:
    """Tracking sequences of four z (three seen in training, one beyond), one each, through a COGOL checkpoint's
    VAE. One protocol, "200-steps"; what it shows depends on the checkpoint, so the result names its file."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {"200-steps": {}}
    BASE: ClassVar[str] = "200-steps"
    HEADLINE: ClassVar[str] = "200-steps"
    """The protocol the summary of docs/results.md quotes."""

    checkpoint: str | None = None
    """A policy file with a VAE (None: the shipped tracking COGOL checkpoint)."""
    z_values: tuple[float, ...] = (0.5, 1.5, 2.5, 3.5)
    length: int = 200
    """Steps per sequence."""
    seed: int = 7
    version: str = BASE

    def __post_init__(self):
        self.z_values = tuple(float(z) for z in self.z_values)
        if not self.z_values or self.length < 2:
            raise ValueError(f"belief: needs at least one z and 2 steps, got z {self.z_values}, length {self.length}")


def run_belief(out_dir: str | Path, exp: BeliefExperiment | None = None) -> dict[str, Any]:
    """Figure 3: the VAE of a COGOL checkpoint on tracking sequences of several z. The belief mean and
    variance against t, and the decoder's one-step reconstruction of the sequence with z = the belief
    mean after all `length` steps. Writes belief.json and belief.png."""
    import torch

    from cogol_ros import data
    from cogol_ros.learn.policy import Policy

    exp = exp or BeliefExperiment()
    z_values, length, seed = tuple(exp.z_values), exp.length, exp.seed
    path = exp.checkpoint or str(ASSETS / "tracking_cogol.safetensors")
    vae = Policy.load(path).vae
    if vae is None:
        raise ValueError(f"{path}: not a checkpoint with a belief")
    seqs = data.generate("tracking", np.asarray(z_values)[:, None], 1, length, seed=seed).sequences
    with torch.no_grad():
        mean, logvar = vae.beliefs(torch.tensor(seqs, dtype=torch.float32))
        z_final = mean[:, -1]
        recon = torch.stack([vae.decode(torch.tensor(seqs[:, t - 1], dtype=torch.float32), z_final)[0]
                             for t in range(1, length)], dim=1).numpy()
    angle = np.unwrap(np.arctan2(seqs[..., 1], seqs[..., 0]), axis=1)
    recon_step = np.arctan2(recon[..., 1], recon[..., 0]) - np.arctan2(seqs[:, :-1, 1], seqs[:, :-1, 0])
    recon_step = (recon_step + np.pi) % (2 * np.pi) - np.pi
    true_step = np.diff(angle, axis=1)
    result = {"experiment": "belief", "protocol": asdict(exp), "checkpoint": path, "z": list(z_values),
              "length": length, "seed": seed,
              "belief_mean": mean.numpy().tolist(), "belief_var": logvar.exp().numpy().tolist(),
              "step_rmse": {f"{z:g}": float(np.sqrt(np.mean((recon_step[i] - true_step[i]) ** 2)))
                            for i, z in enumerate(z_values)},
              "mean_reconstructed_speed": {f"{z:g}": float(recon_step[i].mean() / 0.05) for i, z in enumerate(z_values)}}
    write_result(out_dir, result, lambda png: _plot_belief(result, angle, recon_step, png))
    return result


def _plot_belief(result: dict[str, Any], angle: np.ndarray, recon_step: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean, var = np.asarray(result["belief_mean"]), np.asarray(result["belief_var"])
    t = np.arange(1, mean.shape[1] + 1)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for i, z in enumerate(result["z"]):
        line = axes[0].plot(t, angle[i] - angle[i, 0], label=f"z={z:g} data")[0]
        axes[0].plot(t[1:], np.cumsum(recon_step[i]), "--", color=line.get_color(), label=f"z={z:g} decoder")
        for d in range(mean.shape[2]):
            axes[1].plot(t, mean[i, :, d], color=line.get_color(), ls="-" if d == 0 else ":")
            axes[2].semilogy(t, var[i, :, d], color=line.get_color(), ls="-" if d == 0 else ":")
    axes[0].set(title="target angle: data vs decoder (z = final belief)", xlabel="t", ylabel="rad since t=1")
    axes[1].set(title="belief mean (solid dim 0, dotted dim 1)", xlabel="t")
    axes[2].set(title="belief variance", xlabel="t")
    axes[0].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
