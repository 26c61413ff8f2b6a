"""Exploratory (issue 31, item 3): the paper's off-dynamics idea for the seasonal warehouse's learner, two ways. A
target warehouse's offline record (its situation sequences, no interaction) fine-tunes the learner either through
the known plant on the record itself (`seasonal_hindsight.adapt`) or on demand paths imagined by COGOL's decoder from
the belief over the record (`seasonal_hindsight.imagined_paths`); both are scored against not adapting on the
target's own demand, paired over evaluation episodes.

    python lab/scripts/seasonal_adapt_check.py --model cogol_ros/assets/inventory_seasonal.safetensors \
        --out lab/results/inventory/seasonal-adapt-check      # a few minutes here

Targets: each test pattern (the record: 16 generated sequences of 100 days, as protocol 6-confirmatory gave COGOL;
scored on 64 fresh episodes of the pattern) and the CSV warehouse (the record: its known half; scored on its held-out
half). The evaluation seed is not the confirmatory protocols'. No claim was listed: a descriptive check.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from cogol_ros import data
from cogol_ros.analysis.stats import paired_difference
from cogol_ros.envs import get_spec
from cogol_ros.envs.inventory import calendar_day
from cogol_ros.inventory import base_stock as bs
from cogol_ros.inventory.seasonal_hindsight import SeasonalHindsightPolicy, adapt, belief_vae, imagined_paths
from lab.reproduce.inventory import HISTORY, InventoryExperiment, split_history, write_history
from lab.reproduce.runs import z_key

EVAL_SEED = 424242
RECORD_SEED = 20_261_214  # the offline record of protocol 6-confirmatory (its history seed + 1)


def targets(exp: InventoryExperiment) -> dict[str, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """key -> (record (M, T, 3), z to score on or None, held-out sequences to score on or None)."""
    out = {}
    for z in get_spec("inventory").z_set("test"):
        gen = data.generate("inventory", np.array([z]), 16, seed=RECORD_SEED, **exp.env_kwargs)
        out[z_key(z)] = (gen.sequences, np.asarray(z), None)
    with tempfile.TemporaryDirectory() as tmp:
        known, held_out = split_history(write_history(Path(tmp), exp), exp)
    out[HISTORY] = (known.sequences, None, held_out)
    return out


def score(policy, z, held_out, episodes: int, seed: int = EVAL_SEED) -> np.ndarray:
    """Profit per evaluation episode (N,)."""
    kw = {"action": "order_quantity"}
    if z is not None:
        return bs.evaluate_policy_inventory(policy.with_streams(episodes), z, num_episodes=episodes, seed=seed,
                                            **kw).episode_profit[0]
    return bs.evaluate_on_history(policy.with_streams(len(held_out)), held_out, seed=seed, **kw).episode_profit[0]


def three_ways(base, vae, record: np.ndarray, z, held_out, episodes: int, eval_episodes: int, seed: int = EVAL_SEED
               ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Profit per evaluation episode of the base policy not adapted, adapted through the plant on the record and
    adapted on 256 paths imagined from it ({way: (N,)}), and the imagined demand."""
    rng = np.random.default_rng(7)
    demand, days = record[:, :, 0], calendar_day(record.reshape(-1, 3)).reshape(record.shape[:2])
    plant, _ = adapt(base, demand, days, episodes=episodes, seed=1)
    dream, dream_days = imagined_paths(vae, record, 256, record.shape[1], rng)
    imagined, _ = adapt(base, dream, dream_days, episodes=episodes, seed=1)
    return {name: score(p, z, held_out, eval_episodes, seed)
            for name, p in (("none", base), ("plant", plant), ("imagined", imagined))}, dream


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a seasonal hindsight policy (.safetensors)")
    ap.add_argument("--belief", default="cogol_ros/assets/inventory_cogol.safetensors",
                    help="the COGOL policy file whose VAE imagines the paths")
    ap.add_argument("--out", required=True)
    ap.add_argument("--episodes", type=int, default=30, help="fine-tuning batches, both ways")
    ap.add_argument("--eval-episodes", type=int, default=64)
    ap.add_argument("--only", action="append", default=None, help="target keys to run (tests)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    exp = InventoryExperiment(version="6-confirmatory")
    base = SeasonalHindsightPolicy.load(a.model)
    vae = belief_vae(a.belief)
    rows = {}
    for key, (record, z, held_out) in targets(exp).items():
        if a.only and key not in a.only:
            continue
        profit, dream = three_ways(base, vae, record, z, held_out, a.episodes, a.eval_episodes)
        rows[key] = {"profit": {k: float(v.mean()) for k, v in profit.items()},
                     "record_mean_demand": float(record[:, :, 0].mean()), "imagined_mean_demand": float(dream.mean()),
                     "paired": {f"{x}-{y}": {k: v for k, v in paired_difference(profit[x], profit[y]).items()
                                             if k != "diffs"}
                                for x, y in (("plant", "none"), ("imagined", "none"), ("plant", "imagined"))}}
        p = rows[key]["paired"]
        print(f"{key}: none {profit['none'].mean():.1f}, plant {profit['plant'].mean():.1f} "
              f"({p['plant-none']['mean']:+.2f} [{p['plant-none']['ci95'][0]:+.2f}, {p['plant-none']['ci95'][1]:+.2f}]), "
              f"imagined {profit['imagined'].mean():.1f} ({p['imagined-none']['mean']:+.2f} "
              f"[{p['imagined-none']['ci95'][0]:+.2f}, {p['imagined-none']['ci95'][1]:+.2f}]); mean demand record "
              f"{rows[key]['record_mean_demand']:.1f}, imagined {rows[key]['imagined_mean_demand']:.1f}", flush=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seasonal_adapt_check.json").write_text(json.dumps(
        {"model": a.model, "belief": a.belief, "episodes": a.episodes, "eval_seed": EVAL_SEED, "targets": rows},
        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
