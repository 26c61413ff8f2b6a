"""`cogol reproduce cheetah`: Figures 5 and 6 of the paper on Cheetah-Goal.

The goal jumps backwards in every training pattern and forwards in every test pattern, so a policy has
to run in a direction that training never rewarded; COGOL sees the test patterns only as offline goal
sequences. Situational RL, COGOL without off-dynamics learning and COGOL train with one budget for 3
seeds (no oracle: the protocol compares these three); each is evaluated per z on the
training and the test patterns. The figure shows the patterns (goal against t), the training curves,
the returns per z, and one test episode of each algorithm (x against the goal).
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


CONFIRMATORY_CLAIMS = (
    {"name": "relabelling helps on the test goals", "a": "cogol", "b": "cogol-no-offdyn", "where": "test pooled"},
    {"name": "COGOL above Situational RL on the test goals", "a": "cogol", "b": "situational", "where": "test pooled"},
    {"name": "COGOL above standing still on the test goals", "a": "cogol", "b": "zero-action", "where": "test pooled"},
)
"""The claims of protocol "confirmatory", listed before its run: "a - b > 0" on the 10 seeds' returns pooled over
the four increasing test patterns (the zero action is a fixed reference on the same episodes), Holm over the three."""

CONFIRMATORY_KL = "lab/results/cheetah/relabel-check-decoder-sweep/relabel_check.json#by_train_separation"
"""Where the confirmatory protocol's KL weight comes from (`Protocol.kl_choice`): the pick of rule 'by_train_separation'
among the VAE settings of that relabel check (its command and why: docs/results/cheetah.md, appendix P)."""

CONFIRMATORY_VAE = {"vae_fields": {"reconstruction_steps": 16, "decoder_channels": ()},
                    "train_overrides": {"vae_updates_per_episode": 40}}
"""The confirmatory protocol's VAE training (eq. 2 over 16 transitions, 40 VAE updates per round, a decoder given z
alone), fixed from the VAE check without a return read (docs/results/cheetah.md, section 3 and appendix P)."""

CONFIRMATORY_TUNING = TuningRule(gammas=(0.99, 0.95, 0.9), target_entropies=(None, -12.0),
                                 updates_per_step=(0.5, 1.0), seeds=(100, 101), steps=100_000)
"""Its fair tuning stage: each algorithm's discount, entropy target and update ratio, fitted on the three smaller
training jumps and scored on the held-out largest, 100k steps a candidate (docs/results/cheetah.md, appendix P)."""


@dataclass
class CheetahExperiment(Protocol):
    """3 algos x 3 seeds x 300k steps (256-unit networks), the mixture decoder, KL weight 1 (the field defaults:
    protocol "300k-mixture", the BASE the others override; the earlier "60k": 2497 s on 2 cores here, beside the
    inventory runs; the default, `HEADLINE`, is "confirmatory")."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {
        "60k": {"steps": 60_000, "kl_weight": 0.3, "decoder": None},
        "300k-mixture": {},
        "confirmatory": {"seeds": tuple(range(10)), "seeds_per_job": 2, "kl_choice": CONFIRMATORY_KL,
                         "run_checks": "lab.reproduce.cheetah:run_checks",
                         "tuning": CONFIRMATORY_TUNING, "claims": CONFIRMATORY_CLAIMS, **CONFIRMATORY_VAE},
    }
    """Named protocols, each written before its results: "60k" as first run, "300k-mixture" (300k steps, KL 1, the
    mixture decoder) and "confirmatory" (10 seeds, listed claims, one tuning rule, its VAE and KL chosen without a
    return read; revised four times before a test return was read, for its VAE and its budget, and once changing
    no run or score). Why each, and the revisions: docs/results/cheetah.md, appendix P."""
    BASE: ClassVar[str] = "300k-mixture"
    HEADLINE: ClassVar[str] = "confirmatory"
    """The protocol the summary of docs/results.md quotes."""

    env: str = "cheetah-goal"
    seeds: tuple[int, ...] = (0, 1, 2)
    algos: tuple[str, ...] = ("situational", "cogol-no-offdyn", "cogol")
    steps: int = 300_000
    hidden: tuple[int, ...] = (256, 256)
    kl_weight: float | None = None
    decoder: str | None = "mixture"
    version: str = BASE


def episode_trace(policy_path: str, z, seed: int) -> dict[str, list[float]]:
    """x of the cheetah and the goal over one episode of `z` (the state's rootx and the situation)."""
    from cogol_ros.envs import make_vec
    from cogol_ros.learn.policy import Policy

    policy = Policy.load(policy_path)
    env = make_vec("cheetah-goal", num_envs=1, z=np.asarray(z), autoreset=False)
    obs, info = env.reset(seed=seed)
    x, goal = [float(obs["state"][0, 0])], [float(obs["situation"][0, 0])]
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.step(obs["state"], obs["situation"], z=info["z"]))
        x.append(float(obs["state"][0, 0]))
        goal.append(float(obs["situation"][0, 0]))
        done = bool(terminated[0] or truncated[0])
    return {"x": x, "goal": goal}


def position_coverage(xs: list[list[float]], ahead: float = 0.5) -> dict[str, float]:
    """Where episodes took the cheetah: the shares of steps more than `ahead` m in front of the start and behind it,
    and the extremes of x. Why: a relabelled tuple keeps its training episode's states, so a goal that runs ahead
    of every training state asks the critic about states no tuple holds (coverage in the state, which Theorem
    3.1's tabular condition on situations does not reach)."""
    a = np.concatenate([np.asarray(x, dtype=float) for x in xs])
    return {"ahead": float((a > ahead).mean()), "behind": float((a < -ahead).mean()),
            "max": float(a.max()), "min": float(a.min()), "steps": int(a.size)}


def coverage_check(policies: list[str], seed: int, ahead: float = 0.5) -> dict[str, dict[str, float]]:
    """`position_coverage` of one episode per pattern and policy (`episode_trace`, evaluation seed `seed`), over
    the training and over the test patterns."""
    from cogol_ros.envs import get_spec

    spec = get_spec("cheetah-goal")
    return {name: position_coverage([episode_trace(p, z, seed)["x"] for p in policies for z in spec.z_set(name)],
                                    ahead) for name in ("train", "test")}


def decoder_check(policy_path: str, seed: int, per_z: int = 8, jump: float = 0.2) -> dict[str, dict[str, Any]] | None:
    """What the relabelled goals look like: `lab.checks.decoder_check` on train and test sequences (`per_z`
    per pattern), z = their full-sequence belief: imagined steps c~ - c against the true ones (drift, share
    of jumps forward and backward larger than `jump` m, quantiles, NLL). None: no VAE."""
    import torch

    from cogol_ros import data
    from lab.checks.decoder_check import decoder_check as check
    from cogol_ros.learn.policy import Policy

    vae = Policy.load(policy_path).vae
    if vae is None:
        return None
    gen = torch.Generator().manual_seed(seed)
    return {name: check(vae, data.generate("cheetah-goal", name, per_z, seed=seed).sequences, jump=jump, generator=gen)
            for name in ("train", "test")}


def run_checks(policy_path: str, exp: dict[str, Any]) -> dict[str, Any]:
    """What the assembly (`run_cheetah`) needs of a run's checkpoint (`Protocol.run_checks`): its decoder check, its
    relabel check (protocols with claims) and its episode trace on the figure's test pattern."""
    from cogol_ros.envs import get_spec

    out = {"decoder_check": decoder_check(policy_path, exp["eval_seed"]),
           "trace": episode_trace(policy_path, get_spec("cheetah-goal").z_set("test")[1], exp["eval_seed"])}
    if exp.get("claims"):
        from lab.checks.relabel_check import relabel_check_of

        out["relabel_check"] = relabel_check_of(policy_path, seed=exp["eval_seed"])
    return out


def _checks(r: dict[str, Any], exp: CheetahExperiment) -> dict[str, Any]:
    """A run's `run_checks`: kept in its stored result, else made from its checkpoint; a run without either (one
    finished on another machine before its protocol kept them) has none, which only an algorithm without a VAE
    may lack (its checks are None; it has no trace)."""
    from cogol_ros.learn.agent_input import ALGORITHMS

    if r.get("checks") is not None:
        return r["checks"]
    if Path(r["policy"]).exists():
        return run_checks(r["policy"], asdict(exp))
    if ALGORITHMS[r["algo"]].uses_vae:
        raise FileNotFoundError(f"{r['policy']}: {r['algo']} seed {r['seed']} has no checkpoint and its stored "
                                "result no checks (its decoder and relabel checks need its VAE): train it again")
    return {"decoder_check": None, **({"relabel_check": None} if exp.claims else {})}


def run_cheetah(out_dir: str | Path, exp: CheetahExperiment | None = None) -> dict[str, Any]:
    """Train and evaluate every (algo, seed); write cheetah.json and cheetah.png into out_dir (`cogol reproduce`:
    DIR/cheetah/<protocol>/)."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import rollout

    exp = exp or versioned(CheetahExperiment)
    out = Path(out_dir)
    res = returns_per_z(exp, out)
    runs, train_z, test_z, table = res["runs"], res["train_z"], res["test_z"], res["table"]
    spec = get_spec("cheetah-goal")
    still = {z_key(z): float(rollout("cheetah-goal", lambda obs, info: np.zeros((exp.eval_episodes, 6)), z,
                                     exp.eval_episodes, exp.eval_seed)["return"].mean())
             for name in ("train", "test") for z in spec.z_set(name)}
    show_z = spec.z_set("test")[1]
    checks = {(r["algo"], r["seed"]): _checks(r, exp) for r in runs}
    traces = {}
    for algo in exp.algos:  # the median seed of each algo on the test patterns (the nearest with a trace)
        mine = sorted((r for r in runs if r["algo"] == algo), key=lambda r: np.mean([r["per_z"][z] for z in test_z]))
        for k in sorted(range(len(mine)), key=lambda k: abs(k - len(mine) // 2)):
            r = mine[k]
            if "trace" in checks[r["algo"], r["seed"]]:
                traces[algo] = {**checks[r["algo"], r["seed"]]["trace"], "seed": r["seed"]}
                break
    for r in runs:  # confirmatory protocols also have what the run's relabelled tuples imagine per test pattern
        r.pop("checks", None)
        r.update({k: v for k, v in checks[r["algo"], r["seed"]].items() if k != "trace"})
    patterns = {name: data.generate("cheetah-goal", name, 1, seed=exp.eval_seed).sequences[..., 0].tolist()
                for name in ("train", "test")}
    result = {"experiment": "cheetah", "protocol": asdict(exp), "train_z": train_z, "test_z": test_z,
              "table": table, "runs": runs, "reference": {"zero-action": still},
              "trace_z": z_key(show_z), "traces": traces, "patterns": patterns,
              **timing(runs, time.perf_counter() - res["t0"]), "machine": {"cpus": os.cpu_count()}}
    if res["tuning"] is not None:
        result["tuning"] = res["tuning"]
    if exp.kl_choice is not None:
        result["kl_weight_chosen"] = res["kl_weight"]
    if "cogol" in table and "situational" in table:
        result["gain_test"] = {z: table["cogol"]["per_z"][z]["mean"] - table["situational"]["per_z"][z]["mean"]
                               for z in test_z}
    result["summary"] = experiment_summary(result)
    write_result(out, result, lambda path: plot_cheetah(result, path))
    return result


def plot_cheetah(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lab.reproduce.runs import mean_curve

    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    ax = axes[0, 0]
    for name, style in (("train", "-"), ("test", "--")):
        for z, goal in zip(result[f"{name}_z"], result["patterns"][name]):
            ax.step(np.arange(len(goal)), goal, style, where="post", label=f"{name} z=({z})")
    ax.set(title="goal patterns: decreasing (train) and increasing (test)", xlabel="t", ylabel="goal x (m)")
    ax.legend(fontsize=6, ncol=2)
    ax = axes[0, 1]
    for algo in result["table"]:
        steps, ret = mean_curve(result["runs"], algo)
        ax.plot(steps, ret, label=algo)
    ax.set(title="training return (train patterns, mean over seeds)", xlabel="environment steps", ylabel="return")
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    zs = result["train_z"] + result["test_z"]
    algos = list(result["table"])
    width = 0.8 / len(algos)
    x = np.arange(len(zs))
    for i, algo in enumerate(algos):
        m = np.array([result["table"][algo]["per_z"][z]["mean"] for z in zs])
        ci = np.array([result["table"][algo]["per_z"][z]["ci95"] for z in zs])
        ax.bar(x + (i - (len(algos) - 1) / 2) * width, m, width, yerr=np.abs(ci.T - m), capsize=2, label=algo)
    ax.plot(x, [result["reference"]["zero-action"][z] for z in zs], "k:", label="zero action")
    ax.set_xticks(x, [f"{z}\n({'test' if z in result['test_z'] else 'train'})" for z in zs], fontsize=6)
    ax.set(title="return per pattern z = (jump size, jump prob), 95% CI over seeds", ylabel="return")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    for algo, tr in result["traces"].items():
        ax.plot(tr["x"], label=f"{algo} (seed {tr['seed']}): x")
    any_trace = next(iter(result["traces"].values()))
    ax.step(np.arange(len(any_trace["goal"])), any_trace["goal"], "k--", where="post", label="goal")
    ax.set(title=f"one test episode, z=({result['trace_z']}), median seed", xlabel="t", ylabel="x (m)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
