"""The hindsight learner on its own training distribution, before the benchmark: no benchmark instance is involved.

Problems are drawn from the protocol's `ProblemDistribution` with its cycles switched off (capped base-stock, the
reference, is a stationary rule) and a seed of their own. On each, capped base-stock is tuned with the *true*
demand distribution (a reference with more information than the learner: `online_cbs.tune_cbs_under`, a stencil
search from the newsvendor levels on simulated paths of the true distribution), and both it and the learned
policy run the same demand (common random numbers) from a cold start: the learner sees only its censored sales.
Reported per problem and on average: the learner's mean profit over the first T periods relative to CBS's, and
its cost per period after `warmup` (a long run with known parameters) relative to CBS's.

    PYTHONPATH=. .venv/bin/python lab/scripts/hindsight_check.py --policy lab/results/lost-sales-learned/lyu16-learned/runs/hindsight-no-belief/seed0/policy.safetensors --name hindsight-no-belief

Writes (or adds its entry to) lab/results/lost-sales-learned/hindsight-check/hindsight_check.json.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.envs.lost_sales_env import model_of, recording_levels
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, tune_cbs_under
from cogol_ros.inventory.hindsight_po import HindsightPolicy

CHECK = {"problems": 24, "trajectories": 200, "periods": 2000, "horizons": (200, 1000, 2000), "warmup": 500,
         "seed": 2027, "tune": {"paths": 64, "sim_periods": 600, "sim_warmup": 100}, "rounds": 30}


def tuned_cbs(z_row, lead_time: int, penalty: float, holding: float, tune: dict, rounds: int, seed: int):
    """(S, r) of CBS tuned with the true demand distribution of one problem."""
    model = model_of(z_row)
    support = int(max(64, model.quantile(0.99999) + 2))
    pmf = model.pmf(support)[None, :]
    level = recording_levels(np.atleast_2d(z_row), np.array([lead_time]), np.array([penalty]), np.array([holding]))
    cap = np.array([int(np.ceil(model.mean() + np.sqrt(model.variance())))])
    cfg = replace(OnlineCBSConfig(), **tune)
    return tune_cbs_under(pmf, lead_time, holding, penalty, level, cap, rounds, cfg, np.random.default_rng(seed))


def run(policy, demand, lead_time, penalty, holding, horizons, warmup):
    """`policy` ("cbs": (S, r); else an `evaluate.Acting`) from a cold start on every row of `demand` (N, T), with
    the censored situations the env gives: per-row profit per period over the first T of `horizons`, and the
    cost per period after `warmup`."""
    n, length = demand.shape
    plant = LostSalesBatch(n, lead_time, penalty, holding)
    if not isinstance(policy, tuple):
        policy = policy.with_streams(n)
        policy.reset()
    c = np.column_stack([np.zeros(n), np.ones(n), np.ones(n), np.zeros(n)])
    profit, cost, prefix = np.zeros(n), np.zeros(n), {}
    for t in range(length):
        if isinstance(policy, tuple):
            q = capped_base_stock(policy[0], plant.position, policy[1])
        else:
            q = policy.step(plant.features(), c)[:, 0]
        out = plant.step(np.rint(np.clip(q, 0, 60)).astype(np.int64), demand[:, t])
        profit += out.profit
        if t >= warmup:
            cost += out.cost
        c = np.column_stack([out.sales, out.stockout, np.ones(n), np.zeros(n)]).astype(np.float64)
        if t + 1 in horizons:
            prefix[t + 1] = profit / (t + 1)
    return prefix, cost / (length - warmup)


def check(policy_path: Path, check: dict) -> dict:
    torch.set_num_threads(1)
    policy = HindsightPolicy.load(policy_path)
    dist = replace(ProblemDistribution.of(policy.cfg.problems), cycle_probability=0.0)
    rng = np.random.default_rng(check["seed"])
    drawn = dist.sample(check["problems"], rng)
    rows = []
    for i in range(check["problems"]):
        z, lt = drawn["z"][i], int(drawn["lead_time"][i])
        p, h = float(drawn["penalty"][i]), float(drawn["holding"][i])
        level, cap = tuned_cbs(z, lt, p, h, check["tune"], check["rounds"], check["seed"] + i)
        demand = model_of(z).sample((check["trajectories"], check["periods"]), rng)
        cbs_profit, cbs_cost = run((level, cap), demand, lt, p, h, check["horizons"], check["warmup"])
        our_profit, our_cost = run(policy, demand, lt, p, h, check["horizons"], check["warmup"])
        row = {"family": model_of(z).family, "mean": float(z[3]), "dispersion": float(z[1]), "lead_time": lt,
               "penalty": p, "cbs": [int(level[0]), int(cap[0])],
               "long_run_cost_relative": float(our_cost.mean() / cbs_cost.mean() - 1.0),
               "cbs_long_run_cost": float(cbs_cost.mean()), "profit": {}}
        for t in check["horizons"]:
            diff = our_profit[t] - cbs_profit[t]
            row["profit"][str(t)] = {"learned": float(our_profit[t].mean()), "cbs_true": float(cbs_profit[t].mean()),
                                     "relative": float(our_profit[t].mean() / cbs_profit[t].mean() - 1.0),
                                     "diff_se": float(diff.std(ddof=1) / np.sqrt(len(diff)))}
        rows.append(row)
        first, last = (str(t) for t in (min(check["horizons"]), max(check["horizons"])))
        print(f"{i:2d} {row['family']:>17} m {row['mean']:5.1f} L {lt:2d} p {p:5.1f}: long-run cost "
              f"{100 * row['long_run_cost_relative']:+.2f}%, profit T={first} "
              f"{100 * row['profit'][first]['relative']:+.2f}%, T={last} {100 * row['profit'][last]['relative']:+.2f}%",
              flush=True)
    mean = {"long_run_cost_relative": float(np.mean([r["long_run_cost_relative"] for r in rows])),
            "profit_relative": {str(t): float(np.mean([r["profit"][str(t)]["relative"] for r in rows]))
                                for t in check["horizons"]}}
    return {"check": check, "policy": str(policy_path), "mean": mean, "problems": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", required=True, type=Path)
    ap.add_argument("--name", required=True)
    ap.add_argument("--out", type=Path, default=Path("lab/results/lost-sales-learned/hindsight-check"))
    ap.add_argument("--problems", type=int, default=CHECK["problems"])
    ap.add_argument("--trajectories", type=int, default=CHECK["trajectories"])
    ap.add_argument("--periods", type=int, default=CHECK["periods"])
    a = ap.parse_args(argv)
    cfg = {**CHECK, "problems": a.problems, "trajectories": a.trajectories, "periods": a.periods}
    cfg["horizons"] = tuple(t for t in CHECK["horizons"] if t <= a.periods)
    cfg["warmup"] = min(CHECK["warmup"], a.periods // 4)
    result = check(a.policy, cfg)
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "hindsight_check.json"
    doc = json.loads(path.read_text()) if path.exists() else {}
    doc[a.name] = result
    path.write_text(json.dumps(doc, separators=(",", ":"), default=list))
    print(json.dumps(result["mean"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
