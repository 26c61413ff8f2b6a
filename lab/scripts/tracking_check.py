"""Diagnostic on the tracking *training* z only: which setting keeps the learned agents far from the PD
tracker told z?

Trains COGOL (by default; `--algo`) with the first tracking protocol's configuration ("5-seeds": 40k steps,
SAC's discount 0.99) at the paper's KL weight, its
seeds as one batched run, once per `--variant` (comma separated overrides: `sac.FIELD=VALUE` for SACConfig,
`FIELD=VALUE` for TrainConfig, `steps=N` for the budget; `default` for none), and prints the mean return per
training z beside the PD tracker told z on the same evaluation episodes. No test z is evaluated, so what this
shows cannot have been read off the protocol's test results.

    python lab/scripts/tracking_check.py --out out/tracking-check --variant default --variant sac.gamma=0.95
    python lab/scripts/tracking_check.py --out out/tracking-check --holdout --variant sac.gamma=0.7   # validation split
"""
from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np


def parse_variant(variant: str) -> tuple[dict, dict, int | None]:
    """(SACConfig overrides, TrainConfig overrides, budget or None) of one `--variant`."""
    sac, train, steps = {}, {}, None
    if variant == "default":
        return sac, train, steps
    for item in variant.split(","):
        key, value = item.split("=", 1)
        value = json.loads(value)
        if key == "steps":
            steps = int(value)
        elif key.startswith("sac."):
            sac[key[4:]] = value
        else:
            train[key] = value
    return sac, train, steps


HOLDOUT = {"z_set": "train_inner", "offline_z_set": "val_extrap"}
"""--holdout: train on tracking's inner training z {0.5, 1, 2}, COGOL's offline data from the held-out highest
training z {2.5}, evaluated on both: how a setting extrapolates, still without a test z."""


def run_variant(job: tuple[str, str, tuple[int, ...], str, bool]) -> dict:
    from lab.reproduce.runs import train_and_eval_group
    from lab.reproduce.tracking import TrackingExperiment

    variant, algo, seeds, out, holdout = job
    sac, train, steps = parse_variant(variant)
    # the base: the first tracking protocol's set-up at the paper's KL weight, SAC's discount 0.99
    exp = TrackingExperiment(seeds=seeds, algos=(algo,), kl_weight=1.0, gamma=None, workers=1,
                             eval_sets=("train_inner", "val_extrap") if holdout else ("train",))
    if steps:
        exp.steps = steps
    exp.train_overrides = {**(HOLDOUT if holdout else {}), **train, **({"sac": sac} if sac else {})}
    folder = ("holdout/" if holdout else "") + variant.replace(",", "_")
    runs = train_and_eval_group((algo, seeds, asdict(exp), str(Path(out) / folder)))
    return {"variant": variant, "runs": runs, "seconds": runs[0]["train_seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--algo", default="cogol")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE[,...]|default")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--holdout", action="store_true",
                    help="train on z {0.5, 1, 2} and validate on the held-out 2.5 (COGOL's offline data from 2.5)")
    a = ap.parse_args()

    from cogol_ros.envs import get_spec
    from lab.reproduce.runs import z_key
    from lab.reproduce.tracking import TrackingExperiment, pd_reference

    seeds = tuple(int(s) for s in a.seeds.split(","))
    exp = TrackingExperiment()
    spec = get_spec("tracking")
    z_eval = np.concatenate([spec.z_set("train_inner"), spec.z_set("val_extrap")]) if a.holdout else spec.z_set("train")
    keys = [z_key(z) for z in z_eval]
    pd = pd_reference(np.array([float(z) for z in keys]), exp.eval_episodes, exp.eval_seed)["pd-told-z"]
    jobs = [(v, a.algo, seeds, a.out, a.holdout) for v in a.variant or ["default"]]
    with ProcessPoolExecutor(max_workers=a.workers) as pool:
        results = list(pool.map(run_variant, jobs))
    rows = {"pd-told-z": {k: pd[k] for k in keys}}
    for r in results:
        rows[f"{a.algo}, {r['variant']}"] = {k: float(np.mean([run["per_z"][k] for run in r["runs"]])) for k in keys}
        rows[f"{a.algo}, {r['variant']}"]["seeds"] = [float(np.mean([run["per_z"][k] for k in keys]))
                                                       for run in r["runs"]]
        rows[f"{a.algo}, {r['variant']}"]["train_seconds_per_seed"] = r["seconds"]
    print(f"{'':>44}" + "".join(f"{'z=' + k:>10}" for k in keys) + f"{'mean':>10}  per seed (mean over z)")
    for name, r in rows.items():
        print(f"{name:>44}" + "".join(f"{r[k]:10.1f}" for k in keys) + f"{np.mean([r[k] for k in keys]):10.1f}  "
              + " ".join(f"{s:.1f}" for s in r.get("seeds", [])))
    Path(a.out).mkdir(parents=True, exist_ok=True)
    name = "tracking_check_holdout.json" if a.holdout else "tracking_check.json"
    (Path(a.out) / name).write_text(json.dumps(rows, separators=(",", ":")))


if __name__ == "__main__":
    main()
