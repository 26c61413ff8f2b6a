"""`cogol reproduce tracking`: Figure 4 of the paper on Tracking-1D. Every algorithm trains with the same budget on the
training z (the oracle on the test z), for several seeds; each trained policy is evaluated per z on the
training and the test z with fixed evaluation seeds. Reported: mean return per z with a 95% bootstrap
interval over seeds (each seed's value is its mean over the evaluation episodes), pooled over the test
z, and COGOL's gain over Situational RL on the extrapolation z. Reference rows: the PD controller told z
and the same controller seeing only c. The protocol is fixed before any result is seen.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lab.reproduce.results import write_result
from lab.reproduce.returns import returns_per_z
from lab.reproduce.runs import Protocol, timing, versioned, z_key
from lab.reproduce.tuning import TuningRule
from cogol_ros.analysis.stats import experiment_summary

ALGOS = ("situational", "cogol-no-offdyn", "cogol", "oracle")

CONFIRMATORY_CLAIMS = (
    {"name": "relabelling helps at z = 3 (beyond the training range)", "a": "cogol", "b": "cogol-no-offdyn",
     "where": "3"},
    {"name": "relabelling helps at z = 3.5 (beyond the training range)", "a": "cogol", "b": "cogol-no-offdyn",
     "where": "3.5"},
    {"name": "COGOL above Situational RL, test pooled", "a": "cogol", "b": "situational", "where": "test pooled"},
    {"name": "COGOL's cost within 10% of the oracle's at z = 1.5", "a": "cogol", "b": "oracle", "where": "1.5",
     "scale": 1.1},
    {"name": "COGOL's cost within 10% of the oracle's at z = 3", "a": "cogol", "b": "oracle", "where": "3",
     "scale": 1.1},
    {"name": "COGOL's cost within 10% of the oracle's at z = 3.5", "a": "cogol", "b": "oracle", "where": "3.5",
     "scale": 1.1},
)
"""The claims of protocol "confirmatory", listed before its run: each "a - scale * b > 0" over the 10 seeds' paired
returns, Holm over the six (docs/results/tracking.md, appendix P)."""

CONFIRMATORY_KL = "lab/results/tracking/relabel-check/relabel_check.json#by_offline_fit"
"""Where the confirmatory protocol's KL weight comes from (`Protocol.kl_choice`): the pick of rule 'by_offline_fit' among
the VAE settings of that relabel check (how it decides: docs/results/tracking.md, appendix P)."""

CONFIRMATORY_TUNING = TuningRule(gammas=(0.99, 0.9, 0.7), target_entropies=(None, -2.0), updates_per_step=(0.5, 1.0),
                                 seeds=(100, 101), steps=40_000)
"""The fair tuning stage of protocol "confirmatory": each algorithm its own discount, entropy target and update ratio
on a held-out z of its own training set (docs/results/tracking.md, appendix P)."""


@dataclass
class TrackingExperiment(Protocol):
    """The tracking experiment's protocol (its field defaults: "10-seeds", the BASE the others override; the
    default, `HEADLINE`, is "confirmatory"): 4 algos x 10 seeds x 40k steps, 10
    evaluation episodes per z; the earlier "5-seeds" by name (`VERSIONS`)."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {
        "5-seeds": {"seeds": (0, 1, 2, 3, 4), "kl_weight": 0.3, "gamma": None},
        "10-seeds": {},
        "10-seeds-validated": {"gamma": 0.9},
        "confirmatory": {"gamma": None, "kl_choice": CONFIRMATORY_KL, "tuning": CONFIRMATORY_TUNING,
                         "claims": CONFIRMATORY_CLAIMS},
    }
    """Named protocols, each written before its results: "5-seeds" as first run, "10-seeds" (KL 1, discount 0.7),
    "10-seeds-validated" (discount 0.9 on a held-out z) and "confirmatory" (listed claims, one tuning rule for
    every algorithm, KL by offline fit). Why each: docs/results/tracking.md, appendix P."""
    BASE: ClassVar[str] = "10-seeds"
    HEADLINE: ClassVar[str] = "confirmatory"
    """The protocol the summary of docs/results.md quotes (section 1; the exploratory ones are in its appendix A.1)."""

    env: str = "tracking"
    seeds: tuple[int, ...] = tuple(range(10))
    algos: tuple[str, ...] = ALGOS
    steps: int = 40_000
    kl_weight: float | None = None
    gamma: float | None = 0.7
    version: str = BASE


def pd_reference(z_values: np.ndarray, episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """Mean return per z of the PD tracker told z, and of the same tracker seeing only c."""
    from cogol_ros.envs.tracking import pd_controller
    from cogol_ros.learn.evaluate import rollout

    out: dict[str, dict[str, float]] = {"pd-told-z": {}, "pd-only-c": {}}
    for z in z_values:
        for name, told in (("pd-told-z", True), ("pd-only-c", False)):
            def act(obs, info, told=told):
                z_hat = info["z"][:, 0] if told else np.zeros(len(info["z"]))
                return pd_controller(obs["state"], obs["situation"], z_hat)
            out[name][f"{z:g}"] = float(rollout("tracking", act, np.array([z]), episodes, seed)["return"].mean())
    return out


def decoder_check(policy_path: str, seed: int, per_z: int = 8) -> dict[str, dict[str, float]] | None:
    """What the relabelled targets look like: per test z, on `per_z` fresh sequences of the true process with
    z = each sequence's full-sequence belief mean, the target speed the decoder imagines (the wrapped angle
    step of c~ ~ p_theta(. | c, z) over dt) against the true z, and the spread of the imagined and true
    angle steps. None: the policy has no VAE."""
    import torch

    from cogol_ros import data
    from cogol_ros.envs.tracking import DT, TargetOnCircle, wrap
    from cogol_ros.learn.policy import Policy

    vae = Policy.load(policy_path).vae
    if vae is None:
        return None
    d = data.generate("tracking", "test", per_z, seed=seed + 40_009)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        c = torch.tensor(d.sequences, dtype=torch.float32)
        z = vae.beliefs(c)[0][:, -1]
        m, t = c.shape[0], c.shape[1] - 1
        prev = c[:, :-1].reshape(m * t, -1)
        imagined = vae.sample_next(prev, z[:, None].expand(-1, t, -1).reshape(m * t, -1), generator=gen).numpy()
    prev = prev.numpy()
    im_step = wrap(TargetOnCircle.angle(imagined) - TargetOnCircle.angle(prev)).reshape(m, t)
    true_step = wrap(np.diff(TargetOnCircle.angle(d.sequences), axis=1))
    out = {}
    for zv in np.unique(d.z[:, 0]):
        rows = d.z[:, 0] == zv
        out[f"{zv:g}"] = {"imagined_speed": float(im_step[rows].mean() / DT), "true_speed": float(true_step[rows].mean() / DT),
                          "imagined_step_std": float(im_step[rows].std()), "true_step_std": float(true_step[rows].std())}
    return out


def run_tracking(out_dir: str | Path, exp: TrackingExperiment | None = None) -> dict[str, Any]:
    """Train and evaluate every (algo, seed); write tracking.json and tracking.png into out_dir (`cogol reproduce`:
    DIR/tracking/<protocol>/)."""
    from cogol_ros.envs import get_spec

    exp = exp or versioned(TrackingExperiment)
    out = Path(out_dir)
    res = returns_per_z(exp, out)
    runs, train_z, test_z, table = res["runs"], res["train_z"], res["test_z"], res["table"]
    extrap = [z_key(z) for z in get_spec("tracking").z_set("test_extrap")]
    result = {"experiment": "tracking", "protocol": asdict(exp), "train_z": train_z, "test_z": test_z,
              "extrapolation_z": extrap, "table": table, "runs": runs,
              "reference": pd_reference(np.array([float(z) for z in train_z + test_z]), exp.eval_episodes, exp.eval_seed),
              **timing(runs, time.perf_counter() - res["t0"]), "machine": {"cpus": os.cpu_count()}}
    if "cogol" in table and "situational" in table:
        result["gain_extrapolation"] = {
            z: table["cogol"]["per_z"][z]["mean"] - table["situational"]["per_z"][z]["mean"] for z in extrap}
    if res["tuning"] is not None:
        result["tuning"] = res["tuning"]
    if exp.kl_choice is not None:
        result["kl_weight_chosen"] = res["kl_weight"]
    for r in runs:
        r["decoder_check"] = decoder_check(r["policy"], exp.eval_seed)
        if exp.claims:  # confirmatory protocols: what the run's relabelled tuples imagine per test z
            from lab.checks.relabel_check import relabel_check_of

            r["relabel_check"] = relabel_check_of(r["policy"], seed=exp.eval_seed)
    result["summary"] = experiment_summary(result)
    write_result(out, result, lambda path: plot_tracking(result, path))
    return result


def plot_tracking(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    zs = result["train_z"] + result["test_z"]
    order = sorted(zs, key=float)
    fig, ax = plt.subplots(figsize=(8, 4))
    algos = list(result["table"])
    width = 0.8 / max(len(algos), 1)
    x = np.arange(len(order))
    for i, algo in enumerate(algos):
        m = np.array([result["table"][algo]["per_z"][z]["mean"] for z in order])
        ci = np.array([result["table"][algo]["per_z"][z]["ci95"] for z in order])
        ax.bar(x + (i - (len(algos) - 1) / 2) * width, m, width, yerr=np.abs(ci.T - m), capsize=2, label=algo)
    for name, style in (("pd-told-z", "k--"), ("pd-only-c", "k:")):
        ax.plot(x, [result["reference"][name][z] for z in order], style, label=name)
    ax.set_xticks(x, [f"{z}\n({'test' if z in result['test_z'] else 'train'})" for z in order])
    ax.set_xlabel("target speed z (rad/s)")
    ax.set_ylabel("return (mean over seeds, 95% CI)")
    ax.set_title("Tracking-1D: returns per z")
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
