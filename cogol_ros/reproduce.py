"""`cogol reproduce NAME`: experiments that write their results (JSON + PNG) into an output folder.

tracking: Figure 4 of the paper on Tracking-1D. Every algorithm trains with the same budget on the
training z (the oracle on the test z), for several seeds; each trained policy is evaluated per z on the
training and the test z with fixed evaluation seeds. Reported: mean return per z with a 95% bootstrap
interval over seeds (each seed's value is its mean over the evaluation episodes), pooled over the test
z, and COGOL's gain over Situational RL on the extrapolation z. Reference rows: the PD controller told z
and the same controller seeing only c. The protocol is fixed before any result is seen.
"""
from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ALGOS = ("situational", "cogol-no-offdyn", "cogol", "oracle")


@dataclass
class TrackingExperiment:
    """The tracking experiment's protocol."""

    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    algos: tuple[str, ...] = ALGOS
    steps: int = 40_000
    hidden: tuple[int, ...] = (128, 128)
    eval_episodes: int = 10
    eval_seed: int = 10_000
    workers: int = 2
    """Training runs in parallel (one torch thread each)."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra TrainConfig fields (tests use tiny budgets)."""


def _train_and_eval(job: tuple[str, int, dict, str]) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from cogol_ros.envs import get_spec
    from cogol_ros.evaluate import evaluate_policy
    from cogol_ros.policy import Policy
    from cogol_ros.sac import SACConfig
    from cogol_ros.trainer import TrainConfig, Trainer

    algo, seed, exp, out = job
    overrides = dict(exp["train_overrides"])
    sac = SACConfig(**{"hidden": tuple(exp["hidden"]), **overrides.pop("sac", {})})
    cfg = TrainConfig(env="tracking", algo=algo, total_steps=exp["steps"], seed=seed, sac=sac, **overrides)
    run_dir = Path(out) / f"{algo}_s{seed}"
    t0 = time.perf_counter()
    path, wall = run_dir / "policy.safetensors", None
    finished = (run_dir / "train.json").exists() and path.exists()
    if finished:  # an interrupted experiment re-run trains only what is missing
        history = json.loads((run_dir / "train.json").read_text())
        want = json.loads(json.dumps(cfg.to_dict(), default=str))
        saved = {k: v for k, v in history["config"].items() if not (k == "vae" and want["vae"] is None)}
        finished = saved == {k: v for k, v in want.items() if k in saved} and len(saved) >= len(want) - 1 \
            and history["history"][-1]["step"] >= cfg.total_steps
    if not finished:
        path = Trainer(cfg, run_dir).run(progress=False, tensorboard=False)
        wall = time.perf_counter() - t0
    spec = get_spec("tracking")
    policy = Policy.load(path)
    rows = {name: evaluate_policy(policy, "tracking", spec.z_set(name), episodes=exp["eval_episodes"],
                                  seed=exp["eval_seed"]) for name in ("train", "test")}
    per_z = {f"{r['z'][0]:g}": r["mean"] for name in rows for r in rows[name]["per_z"]}
    return {"algo": algo, "seed": seed, "per_z": per_z, "train_seconds": wall}


def pd_reference(z_values: np.ndarray, episodes: int, seed: int) -> dict[str, dict[str, float]]:
    """Mean return per z of the PD tracker told z, and of the same tracker seeing only c."""
    from cogol_ros.envs.tracking import pd_controller
    from cogol_ros.evaluate import rollout

    out: dict[str, dict[str, float]] = {"pd-told-z": {}, "pd-only-c": {}}
    for z in z_values:
        for name, told in (("pd-told-z", True), ("pd-only-c", False)):
            def act(obs, info, told=told):
                z_hat = info["z"][:, 0] if told else np.zeros(len(info["z"]))
                return pd_controller(obs["state"], obs["situation"], z_hat)
            out[name][f"{z:g}"] = float(rollout("tracking", act, np.array([z]), episodes, seed)["return"].mean())
    return out


def run_tracking(out_dir: str | Path, exp: TrackingExperiment | None = None) -> dict[str, Any]:
    """Train and evaluate every (algo, seed); write tracking.json and tracking.png into out_dir."""
    from cogol_ros.envs import get_spec
    from cogol_ros.evaluate import bootstrap_ci

    exp = exp or TrackingExperiment()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(a, s, asdict(exp), str(out / "runs")) for a in exp.algos for s in exp.seeds]
    t0 = time.perf_counter()
    if exp.workers > 1:
        with ProcessPoolExecutor(max_workers=exp.workers) as pool:
            runs = list(pool.map(_train_and_eval, jobs))
    else:
        runs = [_train_and_eval(j) for j in jobs]
    spec = get_spec("tracking")
    train_z = [f"{z:g}" for z in spec.z_set("train")[:, 0]]
    test_z = [f"{z:g}" for z in spec.z_set("test")[:, 0]]
    extrap = [f"{z:g}" for z in spec.z_set("test_extrap")[:, 0]]
    table: dict[str, Any] = {}
    for algo in exp.algos:
        mine = [r for r in runs if r["algo"] == algo]
        per_z = {}
        for z in train_z + test_z:
            v = np.array([r["per_z"][z] for r in mine])
            per_z[z] = {"mean": float(v.mean()), "ci95": bootstrap_ci(v), "seeds": v.tolist()}
        pooled = np.array([np.mean([r["per_z"][z] for z in test_z]) for r in mine])
        table[algo] = {"per_z": per_z, "test_pooled": {"mean": float(pooled.mean()), "ci95": bootstrap_ci(pooled)}}
    result = {"experiment": "tracking", "protocol": asdict(exp), "train_z": train_z, "test_z": test_z,
              "extrapolation_z": extrap, "table": table, "runs": runs,
              "reference": pd_reference(np.array([float(z) for z in train_z + test_z]), exp.eval_episodes, exp.eval_seed),
              "wall_seconds": time.perf_counter() - t0, "machine": {"cpus": os.cpu_count()}}
    if "cogol" in table and "situational" in table:
        result["gain_extrapolation"] = {
            z: table["cogol"]["per_z"][z]["mean"] - table["situational"]["per_z"][z]["mean"] for z in extrap}
    (out / "tracking.json").write_text(json.dumps(result, indent=1))
    plot_tracking(result, out / "tracking.png")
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


EXPERIMENTS = {"tracking": run_tracking}


def run_belief(out_dir: str | Path, checkpoint: str | None = None, z_values: tuple[float, ...] = (0.5, 1.5, 2.5, 3.5),
               length: int = 200, seed: int = 7) -> dict[str, Any]:
    """Figure 3: the VAE of a COGOL checkpoint on tracking sequences of several z. The belief mean and
    variance against t, and the decoder's one-step reconstruction of the sequence with z = the belief
    mean after all `length` steps. Writes belief.json and belief.png."""
    import torch

    from cogol_ros import data
    from cogol_ros.policy import Policy

    path = checkpoint or str(Path(__file__).resolve().parent / "assets" / "tracking_cogol.safetensors")
    vae = Policy.load(path).vae
    if vae is None:
        raise ValueError(f"{path}: not a checkpoint with a belief")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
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
    result = {"experiment": "belief", "checkpoint": path, "z": list(z_values), "length": length, "seed": seed,
              "belief_mean": mean.numpy().tolist(), "belief_var": logvar.exp().numpy().tolist(),
              "step_rmse": {f"{z:g}": float(np.sqrt(np.mean((recon_step[i] - true_step[i]) ** 2)))
                            for i, z in enumerate(z_values)},
              "mean_reconstructed_speed": {f"{z:g}": float(recon_step[i].mean() / 0.05) for i, z in enumerate(z_values)}}
    (out / "belief.json").write_text(json.dumps(result))
    _plot_belief(result, angle, recon_step, out / "belief.png")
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


EXPERIMENTS["belief"] = lambda out, exp=None: run_belief(out)
