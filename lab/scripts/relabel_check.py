"""What relabelled tuples get wrong, per test z: the VAE of a protocol's COGOL run (trained as the trainer trains
it, without RL: `lab.checks.relabel_check.train_vae`), then c~ of relabelled training tuples against the
true test process (`relabel_check`). One `--variant` per VAE setting (comma separated `vae.FIELD=VALUE` for
VAEConfig, `FIELD=VALUE` for TrainConfig; `default`: the protocol's), each over `--seeds`. No RL, no returns.

    python lab/scripts/relabel_check.py tracking --protocol 10-seeds-validated --variant default --variant vae.kl_weight=0.3 \
        --out lab/results/relabel-check/tracking/relabel_check.json
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

EXPERIMENT = {"tracking": "tracking", "cheetah-goal": "cheetah", "inventory": "inventory"}


def parse_variant(variant: str) -> tuple[dict, dict]:
    """(VAEConfig overrides, TrainConfig overrides) of one `--variant`."""
    vae, train = {}, {}
    if variant == "default":
        return vae, train
    for item in variant.split(","):
        key, value = item.split("=", 1)
        value = json.loads(value) if value not in ("gaussian", "mixture", "rotation") else value
        (vae if key.startswith("vae.") else train)[key.removeprefix("vae.")] = value
    return vae, train


def base_config(env: str, protocol: str | None, algo: str, seed: int):
    """The TrainConfig of `algo`, seed `seed`, under the experiment's protocol (None: its LATEST)."""
    from lab.reproduce.experiments import protocol as get_protocol
    from lab.reproduce.runs import train_config

    exp, _ = get_protocol(EXPERIMENT[env], protocol)
    return train_config(algo, seed, asdict(exp)), exp


def check_variant(env: str, protocol: str | None, algo: str, variant: str, seed: int, tuples: int,
                  save_vaes: str | None = None) -> dict:
    import torch

    from lab.checks.belief_separation import belief_separation_of
    from lab.checks.decoder_check import belief_separation
    from lab.checks.relabel_check import offline_fit, relabel_check, train_vae
    from cogol_ros.learn.trainer import TrainConfig
    from cogol_ros import data
    from cogol_ros.envs import get_spec

    torch.set_num_threads(1)
    cfg, exp = base_config(env, protocol, algo, seed)
    vae_over, train_over = parse_variant(variant)
    d = cfg.to_dict()
    spec = get_spec(cfg.env, **cfg.env_kwargs)
    d["vae"] = {**(d["vae"] or {"situation_dim": spec.situation_dim}), **vae_over}
    d.update(train_over)
    cfg = TrainConfig.from_dict(d)
    t0 = time.perf_counter()
    vae = train_vae(cfg)
    seconds = time.perf_counter() - t0
    rng = np.random.default_rng(seed + 5)
    train_seqs = vae["train_sequences"]
    flat = train_seqs[:, :-1].reshape(-1, train_seqs.shape[-1])
    situations = flat[rng.choice(len(flat), size=min(tuples, len(flat)), replace=False)]
    offline = vae["offline"] or data.generate(cfg.env, "test", cfg.num_offline_per_z, seed=seed + 10_007,
                                              **cfg.env_kwargs)
    res = relabel_check(vae["vae"], cfg.env, offline.sequences, offline.z, situations, seed=seed,
                        env_kwargs=cfg.env_kwargs)
    fresh = {name: data.generate(cfg.env, name, 8, seed=seed + 30_000 + k, **cfg.env_kwargs)
             for k, name in enumerate(("train", "test"))}
    # the same check from situations the test process itself visits: where it differs from the training
    # tuples' c, the decoder extrapolates in c (relabelling asks it for test dynamics from training situations)
    test_flat = fresh["test"].sequences[:, :-1].reshape(-1, train_seqs.shape[-1])
    test_c = test_flat[rng.choice(len(test_flat), size=min(tuples, len(test_flat)), replace=False)]
    res_test_c = relabel_check(vae["vae"], cfg.env, offline.sequences, offline.z, test_c, seed=seed,
                               env_kwargs=cfg.env_kwargs)
    if save_vaes:
        from safetensors.torch import save_file

        folder = Path(save_vaes)
        folder.mkdir(parents=True, exist_ok=True)
        name = variant.replace("vae.", "").replace("=", "-").replace(",", "_")
        save_file({k: v.contiguous() for k, v in vae["vae"].state_dict().items()}, folder / f"{name}_s{seed}.safetensors",
                  metadata={"vae_config": json.dumps(asdict(vae["vae"].config))})
    sep = {name: belief_separation(vae["vae"], f.sequences, f.z) for name, f in fresh.items()}
    # the choice criterion: the decoder on held-out offline test situations, no z used
    fit = offline_fit(vae["vae"], cfg.env, fresh["test"].sequences, seed=seed, env_kwargs=cfg.env_kwargs)
    per_latent = belief_separation_of(vae["vae"], cfg.env, per_z=16, env_kwargs=cfg.env_kwargs)
    return {"variant": variant, "seed": seed, "algo": algo, "per_z": res, "per_z_from_test_c": res_test_c,
            "belief_separation": sep, "offline_fit": fit,
            "belief_per_latent": per_latent,
            "vae_config": asdict(vae["vae"].config), "seconds": seconds,
            "final_loss": vae["losses"][-1] if vae["losses"] else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env", choices=sorted(EXPERIMENT))
    ap.add_argument("--protocol", default=None)
    ap.add_argument("--algo", default="cogol")
    ap.add_argument("--variant", action="append", default=[])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--tuples", type=int, default=4000, help="relabelled training tuples per test z")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--out", required=True, help="JSON file")
    ap.add_argument("--replot", action="store_true", help="only redraw the figures of an existing --out JSON")
    ap.add_argument("--tables", action="store_true", help="only print the markdown tables of an existing --out JSON")
    ap.add_argument("--save-vaes", action="store_true", help="keep each trained VAE beside the JSON (<stem>_vaes/)")
    a = ap.parse_args()
    if a.tables:
        print(tables(json.loads(Path(a.out).read_text())))
        return
    if a.replot:  # redraw, and mark the file complete when it holds every --variant x --seeds row
        out = json.loads(Path(a.out).read_text())
        ORDER.update({v: i for i, v in enumerate(a.variant)})
        out["summary"] = summarise(out["rows"])
        out["choice"] = choose(out["summary"])
        have = {(r["variant"], r["seed"]) for r in out["rows"]}
        want = {(v, int(s)) for v in a.variant for s in a.seeds.split(",")}
        out["complete"] = bool(a.variant) and have == want
        Path(a.out).write_text(json.dumps(out, separators=(",", ":")))
        plot_beliefs(out["rows"], Path(a.out))
        plot_summary(out, Path(a.out).with_suffix(".png"))
        return
    seeds = [int(s) for s in a.seeds.split(",")]
    vae_dir = str(Path(a.out).with_name(Path(a.out).stem + "_vaes")) if a.save_vaes else None
    jobs = [(a.env, a.protocol, a.algo, v, s, a.tuples, vae_dir) for v in a.variant or ["default"] for s in seeds]
    ORDER.update({v: i for i, v in enumerate(a.variant or ["default"])})
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = kept_rows(Path(a.out), a.env, a.protocol, a.algo)  # a sweep longer than a session resumes
    done = {(r["variant"], r["seed"]) for r in rows}
    jobs = [j for j in jobs if (j[3], j[4]) not in done]

    def write(row: dict) -> dict:  # each finished job at once, so a long sweep can be read as it goes
        rows.append(row)
        print(json.dumps({"variant": row["variant"], "seed": row["seed"], "seconds": round(row["seconds"]),
                          **{z: {k: round(v, 4) for k, v in r.items() if isinstance(v, float)}
                             for z, r in row["per_z"].items()}}), flush=True)
        out = {"env": a.env, "protocol": a.protocol, "algo": a.algo, "rows": rows, "summary": summarise(rows)}
        out["choice"] = choose(out["summary"])
        Path(a.out).write_text(json.dumps(out, separators=(",", ":")))
        return out

    out = {"env": a.env, "protocol": a.protocol, "algo": a.algo, "rows": rows, "summary": summarise(rows)}
    out["choice"] = choose(out["summary"]) if rows else {}
    if a.workers > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(a.workers) as pool:
            for fut in as_completed([pool.submit(check_variant, *j) for j in jobs]):
                out = write(fut.result())
    else:
        for j in jobs:
            out = write(check_variant(*j))
    want = {(v, s) for v in a.variant or ["default"] for s in seeds}
    out["complete"] = want <= {(r["variant"], r["seed"]) for r in rows}  # then a protocol's kl_choice may read the pick
    Path(a.out).write_text(json.dumps(out, separators=(",", ":")))
    plot_beliefs(rows, Path(a.out))
    plot_summary(out, Path(a.out).with_suffix(".png"))
    for variant, per_z in out["summary"].items():
        print(variant)
        for z, stats in per_z.items():
            print(f"  z={z}: " + ", ".join(f"{k} {v:.4g}" for k, v in stats.items() if isinstance(v, float)))


def kept_rows(path: Path, env: str, protocol: str | None, algo: str) -> list[dict]:
    """The finished rows of an earlier run of the same sweep into `path` (same env, protocol and algo), which a
    re-run keeps instead of training again; [] when there is none."""
    if not path.exists():
        return []
    old = json.loads(path.read_text())
    if (old.get("env"), old.get("protocol"), old.get("algo")) != (env, protocol, algo):
        raise SystemExit(f"{path} holds a sweep of {old.get('env')}/{old.get('protocol')}/{old.get('algo')}, not "
                         f"{env}/{protocol}/{algo}: pick another --out")
    return list(old.get("rows", []))


def choose(summary: dict) -> dict[str, str]:
    """The variant each rule picks from the means over seeds, neither reading a test return or a test z:
    "by_offline_fit" the smallest offline-fit score (the decoder on held-out offline test situations; tracking
    and inventory), "by_train_separation" the largest between/within ratio of the full-sequence beliefs among
    the training patterns (cheetah); ties keep the variant listed first."""
    names = list(summary)
    fit = min(names, key=lambda v: summary[v]["offline_fit"]["score"])
    sep = max(names, key=lambda v: summary[v]["separation_train"]["between_over_within"])
    return {"by_offline_fit": fit, "by_train_separation": sep}


MAIN = {"tracking": "speed", "cheetah-goal": "step", "inventory": "demand"}
"""The quantity each env's figure shows."""


def tables(result: dict) -> str:
    """Markdown: per variant and test z the imagined against the true mean and spread of the env's quantity
    (cheetah: and the jump shares; inventory: and the conditional-mean error), then per variant the choice
    criteria: the offline fit and the belief separation among the training and the test patterns."""
    q, summary = MAIN[result["env"]], result["summary"]
    variants = list(summary)
    zs = [z for z in summary[variants[0]] if f"imagined_{q}_mean" in summary[variants[0]][z]]
    extra = {"cheetah-goal": [("forward jumps", "forward_jumps"), ("backward jumps", "backward_jumps")],
             "inventory": [("bias of the conditional mean", None)]}.get(result["env"], [])
    head = ["variant", "test z", f"imagined {q}", f"true {q}", "imagined std", "true std", "W1"]
    head += [n for n, _ in extra]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for v in variants:
        for z in zs:
            r = summary[v][z]
            cells = [v, z, f"{r[f'imagined_{q}_mean']:.3f}", f"{r[f'true_{q}_mean']:.3f}", f"{r[f'imagined_{q}_std']:.3f}",
                     f"{r[f'true_{q}_std']:.3f}", f"{r[f'{q}_wasserstein']:.3f}"]
            for _, key in extra:
                cells.append(f"{r[f'imagined_{key}']:.3f} / {r[f'true_{key}']:.3f}" if key
                             else f"{100 * r['demand_conditional_bias']:+.1f}%")
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "| variant | offline fit (W1, held-out offline test sequences) | between/within, training patterns "
              "| between/within, test patterns | nearest-centroid accuracy, test | belief KL (nats), test |",
              "|---|---|---|---|---|---|"]
    for v in variants:
        r = summary[v]
        lines.append(f"| {v} | {r['offline_fit']['score']:.3f} | {r['separation_train']['between_over_within']:.3g} | "
                     f"{r['separation_test']['between_over_within']:.3g} | "
                     f"{r['separation_test']['nearest_centroid_accuracy']:.2f} | {r['separation_test']['belief_kl']:.2f} |")
    seeds = sorted({r["seed"] for r in result["rows"]})
    lines += ["", f"Means over seeds {', '.join(map(str, seeds))}; the rules' picks: {result.get('choice')}."]
    return "\n".join(lines)


def plot_summary(result: dict, path: Path) -> None:
    """Per variant and test z: the imagined mean (and spread) of the env's quantity beside the true one, the
    1-Wasserstein distance between them, and each variant's offline-fit score (the choice criterion)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q, summary = MAIN[result["env"]], result["summary"]
    variants = list(summary)
    zs = [z for z in summary[variants[0]] if f"imagined_{q}_mean" in summary[variants[0]][z]]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    x = np.arange(len(zs))
    width = 0.8 / (len(variants) + 1)
    true = [summary[variants[0]][z][f"true_{q}_mean"] for z in zs]
    true_sd = [summary[variants[0]][z][f"true_{q}_std"] for z in zs]
    axes[0].bar(x - 0.4 + width / 2, true, width, yerr=true_sd, color="k", alpha=0.6, label="true process")
    for i, v in enumerate(variants):
        m = [summary[v][z][f"imagined_{q}_mean"] for z in zs]
        sd = [summary[v][z][f"imagined_{q}_std"] for z in zs]
        axes[0].bar(x - 0.4 + (i + 1.5) * width, m, width, yerr=sd, capsize=2, label=v)
        axes[1].plot(x, [summary[v][z][f"{q}_wasserstein"] for z in zs], "o-", label=v)
    axes[0].set(title=f"relabelled tuples: imagined {q} (mean, std) per test z")
    axes[0].legend(fontsize=6)
    axes[1].set(title=f"W1(imagined, true {q}) per test z")
    for ax in axes[:2]:  # a z of several numbers is a long label: slanted, so that neighbours do not overlap
        ax.set_xticks(x)
        ax.set_xticklabels(zs, rotation=25, ha="right", fontsize=7)
    axes[2].bar(np.arange(len(variants)), [summary[v]["offline_fit"]["score"] for v in variants])
    axes[2].set(title="offline fit on held-out test situations (lower: better)", xticks=np.arange(len(variants)))
    axes[2].set_xticklabels(variants, rotation=20, fontsize=7)
    fig.suptitle(f"{result['env']}: what relabelled tuples imagine ({result['protocol'] or 'latest'}, "
                 f"mean over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_beliefs(rows: list[dict], out: Path) -> None:
    """Per variant, the belief per latent over t of its first seed's VAE: <out stem>_belief_<variant>.png."""
    from lab.checks.belief_separation import plot_belief_separation

    for v in dict.fromkeys(r["variant"] for r in rows):
        first = min((r for r in rows if r["variant"] == v), key=lambda r: r["seed"])
        name = v.replace("vae.", "").replace("=", "-").replace(",", "_")
        plot_belief_separation(first["belief_per_latent"], out.with_name(f"{out.stem}_belief_{name}.png"),
                               f"{first['belief_per_latent']['env']}: belief per latent, {v} (seed {first['seed']})")


ORDER: dict[str, int] = {}
"""Each variant's place on the command line (summaries and ties follow it)."""


def summarise(rows: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """Per variant and test z: the mean over seeds of every scalar statistic."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for v in dict.fromkeys(r["variant"] for r in sorted(rows, key=lambda r: ORDER.get(r["variant"], 0))):
        mine = [r for r in rows if r["variant"] == v]
        out[v] = {}
        for z in mine[0]["per_z"]:
            keys = [k for k, x in mine[0]["per_z"][z].items() if isinstance(x, float)]
            out[v][z] = {k: float(np.mean([r["per_z"][z][k] for r in mine])) for k in keys}
        out[v]["offline_fit"] = {k: float(np.mean([r["offline_fit"][k] for r in mine])) for k in mine[0]["offline_fit"]}
        out[v]["belief_per_latent"] = {
            k: np.mean([r["belief_per_latent"]["separation"][k] for r in mine], 0).tolist()
            for k in ("between_over_within_train", "between_over_within_test", "between_over_within_all",
                      "train_test_gap_over_spread")
            if mine[0]["belief_per_latent"]["separation"][k] is not None}
        for split in ("train", "test"):
            out[v][f"separation_{split}"] = {k: float(np.mean([r["belief_separation"][split][k] for r in mine]))
                                            for k in ("between_over_within", "nearest_centroid_accuracy", "belief_kl")}
    return out


if __name__ == "__main__":
    main()
