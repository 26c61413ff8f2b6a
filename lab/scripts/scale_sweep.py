"""Exploratory: the lost-sales rules on equal information across demand scales, lead times and a level shift.

    python lab/scripts/scale_sweep.py --out lab/results/lost-sales-scale            # ~10 min on 2 cores
    python lab/scripts/scale_sweep.py --out /tmp/s --means 10 --leads 2 --trajectories 4 --periods 300   # a smoke run

For each problem (family, mean, L; p = 10, h = 1) every policy meets the same demand matrix (common random numbers):

- `cbs-true`: capped base-stock tuned on a separate sample of the true demand (`tune_cbs_at_scale`): the reference;
- `estimated-cbs`: the scale-free online rule (`inventory.estimated_cbs`), from a cold start (prior 12 a period);
- `online-km-cbs`: the online KM-CBS rule (`inventory.online_cbs`), the same prior (L <= 10 only: its simulator's
  pipeline);
- any policy or rule file given by `--agent NAME=FILE` (the learned models), cold, on the same demand;
- the two online rules again given 100 periods of the target's censored sales before the first order
  ("offline", the paper's off-dynamics data: the target's history, no interaction), recorded under CBS-true.

A level shift (Poisson 10 -> 20 at period 500, L = 3) adds `cbs-oracle`: CBS-true re-tuned at the shift by an
oracle told the change; the rules' detection delay is the period of the estimate's first alarm after the shift.
Profits are per period over the first T periods; paired differences are per trajectory with 95% t intervals.
This was designed after prototype runs of the rule on some of these problems: exploratory, not confirmatory.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.inventory.estimated_cbs import EstimatedCBS, run_estimated_cbs
from cogol_ros.inventory.history_replay import paired
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, simulate_cbs, tune_cbs_at_scale
from cogol_ros.inventory.online_cbs import run_online_cbs

PENALTY, HOLDING = 10.0, 1.0
HORIZONS = (200, 2000)


def offline_history(model: DemandModel, lead: int, level: int, cap: int, n: int, periods: int, seed: int):
    """Censored sales (n, periods) a warehouse ordering by CBS (level, cap) would have recorded."""
    d = model.sample((n, periods), np.random.default_rng(seed))
    batch = LostSalesBatch(n, lead, PENALTY, HOLDING, max_lead_time=max(lead, 1))
    sales, flags = np.zeros((n, periods)), np.zeros((n, periods))
    for t in range(periods):
        q = capped_base_stock(level, batch.position, cap)
        out = batch.step(q, d[:, t])
        sales[:, t], flags[:, t] = out.sales, out.stockout
    return sales, flags


def problem(family: str, mean: float, lead: int, n: int, periods: int, seed: int) -> dict:
    model = DemandModel.stationary(family, mean, 3.0 if family == "negative_binomial" else None)
    horizons = tuple(h for h in HORIZONS if h <= periods) or (periods,)
    s, r, _ = tune_cbs_at_scale(model.sample((32, max(periods, 1000)), np.random.default_rng(seed + 1)), lead,
                                HOLDING, PENALTY, 100)
    demand = model.sample((n, periods), np.random.default_rng(seed + 2))
    runs = {"cbs-true": simulate_cbs(demand, lead, HOLDING, PENALTY, [s], [r], 0, horizons).profit_prefix}
    runs["cbs-true"] = {t: v[0] for t, v in runs["cbs-true"].items()}
    hist = offline_history(model, lead, s, r, n, 100, seed + 3)
    runs["estimated-cbs"] = run_estimated_cbs(demand, lead, HOLDING, PENALTY, horizons)
    runs["estimated-cbs-offline"] = run_estimated_cbs(demand, lead, HOLDING, PENALTY, horizons, history=hist)
    if lead <= 10:
        runs["online-km-cbs"] = run_online_cbs(demand, lead, HOLDING, PENALTY, horizons).profit_prefix
        runs["online-km-cbs-offline"] = run_online_cbs(demand, lead, HOLDING, PENALTY, horizons, history=hist).profit_prefix
    out = {"family": family, "mean": mean, "lead_time": lead, "cbs_true": {"level": s, "cap": r}, "horizons": {},
           "trajectories": {name: {str(t): v[t].round(4).tolist() for t in horizons} for name, v in runs.items()}}
    fill_rows(out)
    return out


PAIRS = (("estimated-cbs", "online-km-cbs"), ("estimated-cbs-offline", "online-km-cbs-offline"),
         ("estimated-cbs", "cbs-true"))


def compact(x):
    """Derived figures (means, intervals) at 6 significant digits and per-trajectory profits at 4 decimals: the
    result file stays small (tracked results are budgeted) and every table figure is unchanged."""
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, list):
        return [compact(v) for v in x]
    if isinstance(x, dict):
        return {k: compact(v) for k, v in x.items()}
    return x


def fill_rows(out: dict, agents: tuple[str, ...] = ()) -> None:
    """Each horizon's row from the per-trajectory profits: means relative to CBS-true, paired differences."""
    runs = {name: {t: np.asarray(v) for t, v in by_t.items()} for name, by_t in out["trajectories"].items()}
    for t, ref in runs["cbs-true"].items():
        row = {name: {"profit": float(v[t].mean()), "relative": float(v[t].mean() / ref.mean())}
               for name, v in runs.items()}
        pairs = PAIRS + tuple((a, b) for a in agents for b in ("estimated-cbs", "cbs-true", "online-km-cbs"))
        for a, b in pairs:
            if a in runs and b in runs:
                row[f"{a} - {b}"] = paired(runs[a][t] - runs[b][t])
        out["horizons"][t] = compact(row)


def agent_runs(path: str, family: str, mean: float, lead: int, n: int, periods: int, seed: int) -> dict:
    """A policy or rule file on the problem's demand (the same matrix as the rules'), from a cold start."""
    from cogol_ros.inventory.agent_files import load_agent_file
    from cogol_ros.inventory.history_replay import Economics, replay

    from cogol_ros.inventory.history_replay import agent_lead_slots

    agent = load_agent_file(path)
    if lead > agent_lead_slots(agent):
        return None  # its state cannot hold this pipeline (the shipped hindsight policy: L <= 10)
    model = DemandModel.stationary(family, mean, 3.0 if family == "negative_binomial" else None)
    demand = model.sample((n, periods), np.random.default_rng(seed + 2))
    run = replay(agent, demand, Economics(lead_time=lead, holding_cost=HOLDING, penalty=PENALTY,
                                                           warmup=0))
    cum = np.cumsum(run["profit"], axis=1)
    horizons = tuple(h for h in HORIZONS if h <= periods) or (periods,)
    return {str(t): (cum[:, t - 1] / t).round(4).tolist() for t in horizons}


def level_shift(n: int, seed: int, lead: int = 3, before: float = 10.0, after: float = 20.0, at: int = 500,
                periods: int = 2000, agents: tuple[str, ...] = ()) -> dict:
    rng = np.random.default_rng(seed)
    demand = np.concatenate([rng.poisson(before, (n, at)), rng.poisson(after, (n, periods - at))], axis=1)
    tune = [DemandModel.stationary("poisson", m).sample((32, 1000), np.random.default_rng(seed + k))
            for k, m in ((1, before), (2, after))]
    (s0, r0, _), (s1, r1, _) = (tune_cbs_at_scale(t, lead, HOLDING, PENALTY, 100) for t in tune)
    # the oracle: CBS-true before, re-tuned CBS-true from the shift on (told when and to what)
    batch = LostSalesBatch(n, lead, PENALTY, HOLDING, max_lead_time=max(lead, 1))
    oracle = np.zeros(n)
    for t in range(periods):
        s, r = (s0, r0) if t < at else (s1, r1)
        oracle += batch.step(capped_base_stock(s, batch.position, r), demand[:, t]).profit
    oracle /= periods
    rule = EstimatedCBS(n, lead, PENALTY, HOLDING)
    batch = LostSalesBatch(n, lead, PENALTY, HOLDING, max_lead_time=max(lead, 1))
    ours, first = np.zeros(n), np.full(n, -1)
    for t in range(periods):
        out = batch.step(rule.order(batch.position), demand[:, t])
        rule.observe(out.sales, out.stockout)
        first = np.where((first < 0) & (rule.estimate.last_alarm >= at), t, first)
        ours += out.profit
    ours /= periods
    km = run_online_cbs(demand, lead, HOLDING, PENALTY, (periods,)).profit_prefix[periods]
    never = simulate_cbs(demand, lead, HOLDING, PENALTY, [s0], [r0], 0, (periods,)).profit_prefix[periods][0]
    delay = first[first >= 0] - at
    from cogol_ros.inventory.agent_files import load_agent_file
    from cogol_ros.inventory.history_replay import Economics, replay

    profit = {"cbs-oracle": oracle, "estimated-cbs": ours, "online-km-cbs": km, "cbs-before-kept": never}
    for spec in agents:
        name, _, agent_file = spec.partition("=")
        econ = Economics(lead_time=lead, holding_cost=HOLDING, penalty=PENALTY, warmup=0)
        profit[name] = replay(load_agent_file(agent_file), demand, econ)["profit"].mean(-1)
    return {"lead_time": lead, "before": before, "after": after, "at": at, "periods": periods,
            "profit": {k: float(v.mean()) for k, v in profit.items()},
            "relative_to_oracle": {k: float(v.mean() / oracle.mean()) for k, v in profit.items() if k != "cbs-oracle"},
            **{f"{k} - cbs-oracle": paired(v - oracle) for k, v in profit.items() if k != "cbs-oracle"},
            "detection_delay": {"detected": int((first >= 0).sum()), "of": n,
                                "median": float(np.median(delay)) if delay.size else None,
                                "p90": float(np.percentile(delay, 90)) if delay.size else None}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--families", nargs="+", default=["poisson", "negative_binomial"])
    ap.add_argument("--means", nargs="+", type=float, default=[0.5, 5.0, 50.0, 500.0, 5000.0])
    ap.add_argument("--leads", nargs="+", type=int, default=[0, 3, 10, 20])
    ap.add_argument("--trajectories", type=int, default=16)
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--agent", action="append", default=[], metavar="NAME=FILE",
                    help="also run this policy or rule file on every problem (a row NAME), paired against the rules")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "scale_sweep.json"
    doc = json.loads(path.read_text()) if path.exists() else {"problems": {}}
    t0 = time.time()
    for fam in a.families:
        for mean in a.means:
            for lead in a.leads:
                key = f"{fam}-m{mean:g}-L{lead}"
                if key not in doc["problems"]:  # resumable: a finished problem is kept
                    doc["problems"][key] = problem(fam, mean, lead, a.trajectories, a.periods, a.seed)
                entry = doc["problems"][key]
                for spec in a.agent:
                    name, _, agent_file = spec.partition("=")
                    if name not in entry["trajectories"] and name not in entry.setdefault("not_run", []):
                        runs = agent_runs(agent_file, fam, mean, lead, a.trajectories, a.periods, a.seed)
                        if runs is None:
                            entry["not_run"].append(name)
                        else:
                            entry["trajectories"][name] = runs
                fill_rows(entry, tuple(spec.partition("=")[0] for spec in a.agent))
                path.write_text(json.dumps(doc, separators=(",", ":")))
                row = doc["problems"][key]["horizons"][str(max(h for h in HORIZONS if h <= a.periods) if a.periods >= 200 else a.periods)]
                print(f"{key}: " + ", ".join(f"{k} {v['relative']:.3f}" for k, v in row.items() if "relative" in v)
                      + f" ({time.time() - t0:.0f} s)", flush=True)
    if "level_shift" not in doc and a.periods >= 2000:
        doc["level_shift"] = compact(level_shift(a.trajectories, a.seed, agents=tuple(a.agent)))
        print("level shift:", json.dumps(doc["level_shift"]["relative_to_oracle"]), doc["level_shift"]["detection_delay"])
    doc["command"] = "python lab/scripts/scale_sweep.py --out " + str(a.out)
    path.write_text(json.dumps(doc, separators=(",", ":")))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
