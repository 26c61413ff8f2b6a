"""Diagnostic on the inventory *training* patterns only: which SAC setting makes protocol 4's residual agents
over-stock?

Trains Situational RL with protocol 4's configuration (the residual base read from the result's protocol), once
per `--variant` (SACConfig fields, comma separated, e.g. `target_entropy=-4`, `gamma=0.9` or
`autotune=false,init_alpha=0.01`; `default` for none), and prints the
training patterns' profit and mean on-hand stock of each beside the EWMA rule (a = 0). No test pattern is
evaluated, so the protocol's test results are not touched by what this shows.

    python lab/scripts/inventory_sac_check.py --out out/sac-check --variant default --variant target_entropy=-4
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--result", default="lab/results/inventory/4-residual/inventory.json")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variant", action="append", default=[], metavar="FIELD=VALUE[,...]|default",
                    help="SACConfig overrides of one run (repeat for more runs)")
    ap.add_argument("--episodes", type=int, default=64)
    a = ap.parse_args()

    import torch

    from cogol_ros.inventory.base_stock import evaluate_policy_inventory
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.policy import Policy
    from lab.reproduce import InventoryExperiment
    from lab.reproduce.runs import train_config, versioned, z_key
    from cogol_ros.inventory.rules import make_rule
    from cogol_ros.learn.trainer import Trainer

    torch.set_num_threads(1)
    protocol = json.loads(Path(a.result).read_text())["protocol"]
    exp = versioned(InventoryExperiment, "4-residual")  # its discount 0.99 is the `default` variant's
    exp.env_kwargs = dict(protocol["env_kwargs"])
    spec = get_spec("inventory", **exp.env_kwargs)
    z_train = spec.z_set("train")

    def kpis(policy) -> dict[str, dict[str, float]]:
        ev = evaluate_policy_inventory(policy.with_streams(len(z_train) * a.episodes), z_train,
                                       num_episodes=a.episodes, seed=exp.eval_seed, **exp.env_kwargs)
        return {z_key(z): {"profit": k["profit"], "mean_on_hand": k["mean_on_hand"], "fill_rate": k["fill_rate"]}
                for z, k in zip(z_train, ev.kpis)}

    rows = {"ewma-order-up-to (a = 0)": kpis(make_rule("ewma-order-up-to", {
        "alpha": exp.env_kwargs["forecast_alpha"], "theta": exp.env_kwargs["base_cover"] / 3}, exp.env_kwargs))}
    for variant in a.variant or ["default"]:
        override = {} if variant == "default" else {k: json.loads(v) for k, v in
                                                    (item.split("=", 1) for item in variant.split(","))}
        d = asdict(exp)
        d["train_overrides"]["sac"] = {**d["train_overrides"]["sac"], **override}
        cfg = train_config("situational", a.seed, d)
        path = Trainer(cfg, Path(a.out) / f"situational_s{a.seed}_{variant}").run(progress=False, tensorboard=False)
        rows[f"situational, {variant}"] = kpis(Policy.load(path))
    keys = list(next(iter(rows.values())))
    print(f"{'':>34}" + "".join(f"{k:>28}" for k in keys) + f"{'mean':>16}")
    for name, r in rows.items():
        print(f"{name:>34}" + "".join(f"{r[k]['profit']:10.1f} / on hand {r[k]['mean_on_hand']:5.1f}" for k in keys)
              + f"{np.mean([r[k]['profit'] for k in keys]):16.1f}")
    (Path(a.out) / "sac_check.json").write_text(json.dumps(rows, separators=(",", ":")))


if __name__ == "__main__":
    main()
