"""Exploratory: why the scale-free rule beats the learned model at some problems of the scale sweep. On each given
problem, every policy from a cold start on the same demand, this records the order-up-to level S and the cap r each
policy orders with, per period, and sets their steady-state means (periods 500 to the end) beside CBS-true's, with
each policy's profit, fill rate and mean on hand.

    python lab/scripts/order_diagnostic.py --out lab/results/lost-sales-scale/order_diagnostic.json
    python lab/scripts/order_diagnostic.py --out /tmp/d.json --problems poisson-m50-L10 --trajectories 4 --periods 600

A problem is FAMILY-mMEAN-LL as the sweep names it (negative binomial of size 3). Economics p = 10, h = 1.
"""
from __future__ import annotations

import argparse
import json
import re
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch
from cogol_ros.inventory import estimated_cbs, scaled_hindsight
from cogol_ros.inventory.agent_files import load_agent_file
from cogol_ros.inventory.history_replay import Economics, replay
from cogol_ros.inventory.lost_sales_rules import simulate_cbs, tune_cbs_at_scale

ROOT = Path(__file__).resolve().parents[2]
PENALTY, HOLDING = 10.0, 1.0
PROBLEMS = ("poisson-m50-L3", "poisson-m50-L10", "poisson-m50-L20", "poisson-m500-L3", "negative_binomial-m50-L10",
            "poisson-m5000-L10")
AGENTS = {"learned": "cogol_ros/assets/lost_sales_scaled.safetensors",
          "rule": "cogol_ros/assets/lost_sales_estimated.json"}


def parse_problem(key: str) -> tuple[str, float, int]:
    m = re.fullmatch(r"(poisson|negative_binomial)-m([\d.]+)-L(\d+)", key)
    if m is None:
        raise ValueError(f"problem {key!r}: expected FAMILY-mMEAN-LL, e.g. poisson-m50-L10")
    return m.group(1), float(m.group(2)), int(m.group(3))


@contextmanager
def recording(module) -> list:
    """Every (level, cap) that `module`'s capped_base_stock is called with, while the block runs."""
    seen, original = [], module.capped_base_stock

    def record(level, position, cap):
        n = np.shape(position)[0]
        seen.append((np.broadcast_to(np.asarray(level, dtype=np.float64), (n,)).copy(),
                     np.broadcast_to(np.asarray(cap, dtype=np.float64), (n,)).copy()))
        return original(level, position, cap)

    module.capped_base_stock = record
    try:
        yield seen
    finally:
        module.capped_base_stock = original


def problem(key: str, n: int, periods: int, seed: int) -> dict:
    family, mean, lead = parse_problem(key)
    model = DemandModel.stationary(family, mean, 3.0 if family == "negative_binomial" else None)
    demand = model.sample((n, periods), np.random.default_rng([seed, 0]))
    s_star, r_star, _ = tune_cbs_at_scale(model.sample((32, max(periods, 1000)), np.random.default_rng([seed, 1])),
                                          lead, HOLDING, PENALTY, 100)
    steady = slice(min(500, periods // 2), periods)
    out = {"cbs_true": {"level": int(s_star), "cap": int(r_star),
                        "profit_per_period": float(simulate_cbs(demand, lead, HOLDING, PENALTY, [s_star], [r_star], 0,
                                                                (periods,)).profit_prefix[periods][0].mean())},
           "lead_demand_mean": mean * (lead + 1), "policies": {}}
    econ = Economics(lead_time=lead, holding_cost=HOLDING, penalty=PENALTY, warmup=0)
    for name, path in AGENTS.items():
        module = scaled_hindsight if path.endswith(".safetensors") else estimated_cbs
        with recording(module) as seen:
            run = replay(load_agent_file(ROOT / path), demand, econ)
        level = np.stack([lv for lv, _ in seen], axis=1)[:, -periods:]
        cap = np.stack([c for _, c in seen], axis=1)[:, -periods:]
        out["policies"][name] = {
            "profit_per_period": float(run["profit"].mean()),
            "steady_profit_per_period": float(run["profit"][:, steady].mean()),
            "fill_rate": float(run["sales"][:, steady].sum() / demand[:, steady].sum()),
            "mean_onhand": float(run["onhand"][:, steady].mean()),
            "level_mean": float(level[:, steady].mean()), "level_sd_over_time": float(level[:, steady].std(axis=1).mean()),
            "cap_mean": float(np.where(np.isfinite(cap), cap, np.nan)[:, steady].mean()),
            "level_over_cbs_true": float(level[:, steady].mean() / s_star),
            "cap_over_cbs_true": float(np.nanmean(np.where(np.isfinite(cap), cap, np.nan)[:, steady]) / r_star)}
    batch = LostSalesBatch(n, lead, PENALTY, HOLDING, max_lead_time=max(lead, 1))
    sales, onhand, profit = (np.zeros((n, periods)) for _ in range(3))
    for t in range(periods):
        res = batch.step(np.minimum(np.maximum(s_star - batch.position, 0), r_star), demand[:, t])
        sales[:, t], onhand[:, t], profit[:, t] = res.sales, res.onhand, res.profit
    out["cbs_true"].update(fill_rate=float(sales[:, steady].sum() / demand[:, steady].sum()),
                           mean_onhand=float(onhand[:, steady].mean()),
                           steady_profit_per_period=float(profit[:, steady].mean()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--problems", nargs="+", default=list(PROBLEMS))
    ap.add_argument("--trajectories", type=int, default=16)
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args(argv)
    for key in a.problems:
        parse_problem(key)
    result = {"command": "python lab/scripts/order_diagnostic.py --out " + a.out, "seed": a.seed,
              "trajectories": a.trajectories, "periods": a.periods,
              "problems": {key: problem(key, a.trajectories, a.periods, a.seed) for key in a.problems}}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(result, separators=(",", ":")))
    for key, r in result["problems"].items():
        c = r["cbs_true"]
        print(f"{key}: CBS-true S {c['level']} r {c['cap']} profit {c['steady_profit_per_period']:.2f} fill "
              f"{c['fill_rate']:.3f} on hand {c['mean_onhand']:.1f}")
        for name, p in r["policies"].items():
            print(f"  {name:8s} S/S* {p['level_over_cbs_true']:.3f} r/r* {p['cap_over_cbs_true']:.3f} profit "
                  f"{p['steady_profit_per_period']:.2f} fill {p['fill_rate']:.3f} on hand {p['mean_onhand']:.1f}")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
