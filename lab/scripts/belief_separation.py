"""How far apart a trained policy's beliefs put the situation patterns: per z, the full-sequence belief mean
and variance (averaged over fresh sequences; the prior is mean 0, variance 1) and its spread, and the distance between the training and the test
patterns' average beliefs in units of the within-pattern spread (0: the belief cannot tell them apart).

    python lab/scripts/belief_separation.py lab/results/cheetah/300k-mixture/runs/cheetah-goal/cogol*_s*/policy.safetensors \
        > lab/results/cheetah/300k-mixture/belief_separation.jsonl

With --env, per latent and over t (`lab.checks.belief_separation`): the VAE that a protocol's COGOL run
trains (trained as the trainer does, without RL: `relabel_check.train_vae`; `--vae FIELD=VALUE` changes its
VAEConfig), or with --policy that of a trained policy; writes belief_separation.json and .png into --out. Each
trained seed's row is kept in --out/rows/seed<N>.json first, so a run cut off after a seed resumes after it.
--lost-sales (inventory): the test patterns are the lost-sales benchmark's demand families instead.

    python lab/scripts/belief_separation.py --env tracking --protocol 10-seeds-validated --seeds 0,1,2 \
        --out lab/results/tracking/belief-separation
"""
from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from cogol_ros import data
from cogol_ros.envs import get_spec
from cogol_ros.learn.policy import Policy


def separation(path: str, per_z: int, seed: int) -> dict:
    policy = Policy.load(path)
    if policy.vae is None:
        raise SystemExit(f"{path}: this policy has no VAE")
    env, spec = policy.meta["env"], get_spec(policy.meta["env"], **policy.meta["env_kwargs"])
    out, centres, spreads = {}, {}, []
    for split in ("train", "test"):
        for z in spec.z_sets[split]:
            seqs = data.generate(env, np.asarray([z]), per_z, spec.episode_length, seed=seed,
                                 **policy.meta["env_kwargs"]).sequences
            with torch.no_grad():
                mean, logvar = (x[:, -1].numpy().astype(np.float64)
                                for x in policy.vae.beliefs(torch.tensor(seqs, dtype=torch.float32)))
            key = ",".join(f"{v:g}" for v in np.atleast_1d(z))
            out[key] = {"split": split, "belief_mean": [round(float(v), 4) for v in mean.mean(0)],
                        "belief_variance": [round(float(v), 4) for v in np.exp(logvar).mean(0)],
                        "spread": float(mean.std(0).mean())}
            centres.setdefault(split, []).append(mean.mean(0))
            spreads.append(mean.std(0).mean())
    gap = float(np.linalg.norm(np.mean(centres["train"], 0) - np.mean(centres["test"], 0)))
    return {"policy": path, "per_z": out, "train_test_gap": gap, "gap_over_spread": gap / float(np.mean(spreads))}


def protocol_kl(env: str, version: str | None) -> dict:
    """{"kl_weight": w} where the env's protocol takes its KL weight from a sweep's pick (`kl_choice`), else {}
    (its own weight stands); a pick not available yet is an error that says to give --vae kl_weight=W."""
    from lab.reproduce.experiments import protocol
    from lab.reproduce.tuning import chosen_kl

    exp = protocol({"cheetah-goal": "cheetah"}.get(env, env), version)[0]
    if getattr(exp, "kl_choice", None) is None:
        return {}
    try:
        return {"kl_weight": chosen_kl(exp.kl_choice)}
    except ValueError as e:
        raise SystemExit(f"{env} protocol {exp.version}: its KL weight is a sweep's pick, not available: {e}; "
                         "give --vae kl_weight=W") from None


def _row_path(out, key: dict):
    from pathlib import Path

    return Path(out) / "rows" / f"seed{key['seed']}.json"


def kept_row(out, key: dict) -> dict | None:
    """The row an earlier run of the same measurement (`key`: env, protocol, algo, VAE changes, sizes, seeds)
    wrote for this seed, or None; a row of another measurement is an error, not a silent reuse."""
    path = _row_path(out, key)
    if not path.exists():
        return None
    kept = json.loads(path.read_text())
    if kept.get("key") != key:
        raise SystemExit(f"{path} holds another measurement's row ({kept.get('key')}, not {key}): give another --out")
    return kept["row"]


def keep_row(out, key: dict, row: dict) -> dict:
    """Write a finished seed's row (rows/seed<N>.json under `out`, atomically), so a cut-off run resumes after it."""
    path = _row_path(out, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"key": key, "row": row}, default=lambda x: np.asarray(x).tolist()))
    tmp.replace(path)
    return json.loads(path.read_text())["row"]


def per_latent(a: argparse.Namespace) -> dict:
    """The per-latent separation over t of each seed's VAE (--env) or of each --policy, and their mean."""
    from dataclasses import asdict

    from lab.checks.belief_separation import belief_separation_of, lost_sales_separation

    def measure(vae, env, env_kwargs):
        if a.lost_sales:
            return lost_sales_separation(vae, a.per_z, a.seed)
        return belief_separation_of(vae, env, a.per_z, a.seed, env_kwargs)

    rows = []
    if a.policy:
        for path in a.policy:
            policy = Policy.load(path)
            if policy.vae is None:
                raise SystemExit(f"{path}: this policy has no VAE")
            rows.append({"policy": path, **measure(policy.vae, policy.meta["env"], policy.meta["env_kwargs"])})
    else:
        import importlib.util
        from pathlib import Path

        from lab.checks.relabel_check import train_vae
        from cogol_ros.learn.trainer import TrainConfig

        spec_ = importlib.util.spec_from_file_location("relabel_check_script", Path(__file__).with_name("relabel_check.py"))
        rc = importlib.util.module_from_spec(spec_)
        spec_.loader.exec_module(rc)
        vae_over, _ = rc.parse_variant(",".join(f"vae.{kv}" for kv in a.vae) if a.vae else "default")
        if "kl_weight" not in vae_over:  # the KL weight the protocol's runs train with (its kl_choice's pick)
            vae_over = {**vae_over, **protocol_kl(a.env, a.protocol)}
        for seed in (int(s) for s in a.seeds.split(",")):
            key = {"env": a.env, "protocol": a.protocol, "algo": a.algo, "vae": list(a.vae), "per_z": a.per_z,
                   "eval_seed": a.seed, "lost_sales": a.lost_sales, "seed": seed}
            kept = kept_row(a.out, key)
            if kept is not None:  # a cut-off run's finished seed: not trained again
                rows.append(kept)
                continue
            cfg, _ = rc.base_config(a.env, a.protocol, a.algo, seed)
            d = cfg.to_dict()
            d["vae"] = {**(d["vae"] or {"situation_dim": get_spec(cfg.env, **cfg.env_kwargs).situation_dim}), **vae_over}
            cfg = TrainConfig.from_dict(d)
            vae = train_vae(cfg)["vae"]
            rows.append(keep_row(a.out, key, {"seed": seed, "vae_config": asdict(vae.config),
                                              **measure(vae, cfg.env, cfg.env_kwargs)}))
    first = rows[0]
    mean_sep = {k: (np.mean([r["separation"][k] for r in rows], 0).tolist() if first["separation"][k] is not None
                    and not isinstance(first["separation"][k], dict) else first["separation"][k])
                for k in first["separation"] if k != "final_variance"}
    mean_sep["final_variance"] = {s: np.mean([r["separation"]["final_variance"][s] for r in rows], 0).tolist()
                                  for s in ("train", "test")}
    traces = {z: {n: np.mean([r["traces"][z][n] for r in rows], 0).tolist() for n in first["traces"][z]}
              for z in first["traces"]}
    return {"env": first["env"], "protocol": a.protocol, "algo": a.algo, "vae": a.vae, "per_z": a.per_z,
            "splits": first["splits"], "separation": mean_sep, "traces": traces,
            "rows": [{k: v for k, v in r.items() if k != "traces"} for r in rows]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="*")
    ap.add_argument("--per-z", type=int, default=16)
    ap.add_argument("--seed", type=int, default=31337)
    ap.add_argument("--env", default=None, help="per latent over t: the VAE of this env's protocol COGOL run")
    ap.add_argument("--policy", action="append", default=[], help="per latent over t: a trained policy's VAE")
    ap.add_argument("--protocol", default=None)
    ap.add_argument("--algo", default="cogol")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--vae", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", default=None, help="folder for belief_separation.json and .png (with --env/--policy)")
    ap.add_argument("--lost-sales", action="store_true",
                    help="inventory: the lost-sales benchmark's demand families as the test patterns")
    a = ap.parse_args()
    torch.set_num_threads(1)  # one thread, as the other check scripts: torch's default oversubscribes a shared machine
    if a.env or a.policy:
        from pathlib import Path

        from lab.checks.belief_separation import plot_belief_separation

        if not a.out:
            raise SystemExit("--env / --policy write into --out DIR")
        result = per_latent(a)
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "belief_separation.json").write_text(json.dumps(result, separators=(",", ":")))
        title = f"{result['env']}: belief per latent ({a.protocol or 'policy'}{', ' + ', '.join(a.vae) if a.vae else ''})"
        plot_belief_separation(result, out / "belief_separation.png", title)
        print(json.dumps(result["separation"]))
        return
    if not a.policies:
        raise SystemExit("name policy files, or --env / --policy with --out")
    for p in a.policies:
        print(json.dumps(separation(p, a.per_z, a.seed)))


if __name__ == "__main__":
    main()
