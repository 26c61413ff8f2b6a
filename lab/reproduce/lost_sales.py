"""`cogol reproduce lost-sales`: the literature's rules on the 16 lost-sales instances, against published figures.

For each instance of `cogol_ros.inventory.lost_sales_benchmark` (h = 1, p in {5, 10}, L in {1, 3, 5, 7},
Poisson or geometric demand of mean 10):

1. base-stock, capped base-stock and constant order are tuned with the true demand distribution (references
   with more information than an agent): every integer candidate of a grid scored on `tune_trajectories`
   trajectories, the best few re-scored on another `trajectories` (`lost_sales_rules.tune_rules`);
2. long-run cost, known parameters: the tuned rules and Zipkin's myopic rule on `trajectories` x `periods`
   periods after `warmup` (a third sample, the same for every rule: common random numbers);
3. cold start (no stock, nothing in transit, no history), unknown demand: mean profit p x sales - h x on hand
   over the first T periods for T in `horizons`, of BS and CBS with the true parameters and of the online rule
   on equal information (`online_cbs`: CBS re-tuned from a Kaplan-Meier estimate of the censored sales), on a
   fourth sample shared by all; differences with CBS are paired per trajectory;
4. against the published figures: the best online method of Lyu, Zhang & Xin (2024) in TED Table 2 per
   (instance, T), and the TED reproduction's BS and CBS costs and levels (see `lost_sales_benchmark`).

Each instance's result is written to out_dir/instances/<id>.json as it finishes, so a killed run resumes.
lost-sales.json carries the benchmark's summary block: {"instances": {id: {"bs_cost", "cbs_cost", "profit":
{T: {...}}}}, "cells_above_published": n}, n counting the cells of `cells_above_published_policy` whose 95%
lower bound (mean - 1.96 se) is above the published value.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cogol_ros.inventory.lost_sales_benchmark import (HORIZONS, INSTANCES, PUBLISHED_GC_LSN_E, PUBLISHED_ONLINE,
                                                      PUBLISHED_SOURCE, TED_LEVELS, TED_REPRODUCTION, ZIPKIN_2008,
                                                      Instance, instance)
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, simulate_cbs, simulate_myopic, tune_rules
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, run_online_cbs
from lab.reproduce.results import write_result

Z95 = 1.959963984540054


@dataclass
class LostSalesExperiment:
    """The protocol (fixed before any run): sample sizes, seeds, horizons. One protocol, "lyu16"."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {"lyu16": {}}
    BASE: ClassVar[str] = "lyu16"
    HEADLINE: ClassVar[str] = "lyu16"

    instances: tuple[str, ...] = tuple(INSTANCES)
    trajectories: int = 1000
    periods: int = 5000
    warmup: int = 100
    tune_trajectories: int = 200
    keep: int = 6
    """Candidates of the tuning grid re-scored on the selection sample."""
    horizons: tuple[int, ...] = HORIZONS
    myopic_trajectories: int = 1000
    online: dict = field(default_factory=dict)
    """OnlineCBSConfig fields over its defaults."""
    seed: int = 19
    zipkin_check: bool = True
    """Also score the rules on Zipkin (2008)'s Table 3(a) instance (Poisson 5, p = 4, L = 4)."""
    version: str = BASE

    def __post_init__(self):
        self.instances = tuple(self.instances)
        self.horizons = tuple(sorted(int(h) for h in self.horizons))
        for i in self.instances:
            instance(i)
        for name in ("trajectories", "periods", "tune_trajectories", "keep", "myopic_trajectories"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"lost-sales: {name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.warmup < self.periods:
            raise ValueError(f"lost-sales: warmup {self.warmup} must be below periods {self.periods}")
        if not self.horizons or self.horizons[0] < 1:
            raise ValueError(f"lost-sales: horizons must be >= 1, got {self.horizons}")
        OnlineCBSConfig(**self.online)


def _mean_se(x: np.ndarray) -> tuple[float, float]:
    x = np.asarray(x, dtype=np.float64).ravel()
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")


def _samples(inst: Instance, exp: LostSalesExperiment, index: int) -> dict[str, np.ndarray]:
    """Four independent demand matrices of the instance (tune, select, long run, cold start)."""
    seq = np.random.SeedSequence([exp.seed, index])
    rngs = [np.random.default_rng(s) for s in seq.spawn(4)]
    length = exp.periods + exp.warmup
    m = inst.demand
    return {"tune": m.sample((exp.tune_trajectories, length), rngs[0]),
            "select": m.sample((exp.trajectories, length), rngs[1]),
            "long_run": m.sample((exp.trajectories, length), rngs[2]),
            "cold": m.sample((exp.trajectories, max(exp.horizons)), rngs[3])}


def _rules(inst: Instance, exp: LostSalesExperiment, d: dict[str, np.ndarray]) -> dict[str, Any]:
    """Tuning and long-run costs of BS, CBS, constant order, myopic."""
    tuned = tune_rules(inst.demand, inst.lead_time, inst.holding, inst.penalty, d["tune"], d["select"],
                       exp.warmup, exp.keep)
    order = ("base_stock", "capped_base_stock", "constant_order")
    run = simulate_cbs(d["long_run"], inst.lead_time, inst.holding, inst.penalty,
                       [tuned[r].level for r in order], [tuned[r].cap for r in order], exp.warmup)
    cost = {r: dict(zip(("mean", "se"), _mean_se(run.cost[i]))) for i, r in enumerate(order)}
    my = simulate_myopic(d["long_run"][:exp.myopic_trajectories], inst.demand, inst.lead_time, inst.holding,
                         inst.penalty, exp.warmup)
    cost["myopic"] = dict(zip(("mean", "se"), _mean_se(my.cost[0])))
    params = {"base_stock": {"level": tuned["base_stock"].level},
              "capped_base_stock": {"level": tuned["capped_base_stock"].level, "cap": tuned["capped_base_stock"].cap},
              "constant_order": {"order": tuned["constant_order"].cap}}
    return {"tuned": params, "long_run_cost": cost,
            "grid_candidates": {r: t.candidates for r, t in tuned.items()}}


def _cold_start(inst: Instance, exp: LostSalesExperiment, d: np.ndarray, params: dict) -> dict[str, Any]:
    cbs = params["capped_base_stock"]
    run = simulate_cbs(d, inst.lead_time, inst.holding, inst.penalty, [params["base_stock"]["level"], cbs["level"]],
                       [NO_LIMIT, cbs["cap"]], 0, exp.horizons)
    online = run_online_cbs(d, inst.lead_time, inst.holding, inst.penalty, exp.horizons,
                            OnlineCBSConfig(**exp.online))
    out = {}
    for t in exp.horizons:
        bs, cb, on = run.profit_prefix[t][0], run.profit_prefix[t][1], online.profit_prefix[t]
        row = {}
        for key, values in (("bs_true", bs), ("cbs_true", cb), ("online_rule", on), ("online_minus_cbs", on - cb)):
            row[key], row[key + "_se"] = _mean_se(values)
        row["published_online"] = PUBLISHED_ONLINE[inst.id][t] if t in PUBLISHED_ONLINE[inst.id] else None
        row["published_gc_lsn_e"] = PUBLISHED_GC_LSN_E[inst.id].get(t)
        out[str(t)] = row
    return out


def _instance_result(inst: Instance, exp: LostSalesExperiment, index: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    d = _samples(inst, exp, index)
    res = {"id": inst.id, "family": inst.family, "penalty": inst.penalty, "lead_time": inst.lead_time,
           "holding": inst.holding, "mean_demand": inst.mean}
    res.update(_rules(inst, exp, d))
    res["cold_start_profit"] = _cold_start(inst, exp, d["cold"], res["tuned"])
    if inst.id in TED_LEVELS:
        bs, s, r = TED_LEVELS[inst.id]
        res["ted_levels"] = {"base_stock": bs, "capped_base_stock": {"level": s, "cap": r}}
    res["wall_seconds"] = time.perf_counter() - t0
    return res


def _zipkin(exp: LostSalesExperiment) -> dict[str, Any]:
    inst = ZIPKIN_2008["instance"]
    d = _samples(inst, exp, 1000)
    rules = _rules(inst, exp, d)
    return {"instance": asdict(inst), "measured": rules["long_run_cost"], "tuned": rules["tuned"],
            "published": {k: v for k, v in ZIPKIN_2008.items() if k not in ("instance", "source")},
            "source": ZIPKIN_2008["source"]}


def summary(per_instance: dict[str, dict[str, Any]], policy: str = "online_rule") -> dict[str, Any]:
    """The issue's summary block from the per-instance results."""
    table, above = {}, {}
    for key in ("online_rule", "cbs_true", "bs_true"):
        above[key] = 0
    for iid, res in per_instance.items():
        profit = {}
        for t, row in res["cold_start_profit"].items():
            profit[t] = {k: row[k] for k in ("cbs_true", "cbs_true_se", "bs_true", "bs_true_se", "online_rule",
                                             "online_rule_se", "online_minus_cbs", "online_minus_cbs_se",
                                             "published_online")}
            if row["published_online"] is not None:
                for key in above:
                    above[key] += int(row[key] - Z95 * row[key + "_se"] > row["published_online"])
        table[iid] = {"bs_cost": res["long_run_cost"]["base_stock"]["mean"],
                      "cbs_cost": res["long_run_cost"]["capped_base_stock"]["mean"], "profit": profit}
    bs = [r["bs_cost"] for r in table.values()]
    cbs = [r["cbs_cost"] for r in table.values()]
    out = {"instances": table, "cells_above_published": above[policy], "cells_above_published_policy": policy,
           "cells_above_published_by_policy": above,
           "cells": sum(1 for r in per_instance.values() for row in r["cold_start_profit"].values()
                        if row["published_online"] is not None)}
    if set(per_instance) == set(INSTANCES):
        out["ted_reproduction"] = {
            "mean_bs_cost": float(np.mean(bs)), "mean_cbs_cost": float(np.mean(cbs)),
            "published_mean_bs_cost": TED_REPRODUCTION["mean_bs_cost"],
            "published_mean_cbs_cost": TED_REPRODUCTION["mean_cbs_cost"],
            "bs_relative_difference": float(np.mean(bs)) / TED_REPRODUCTION["mean_bs_cost"] - 1.0,
            "cbs_relative_difference": float(np.mean(cbs)) / TED_REPRODUCTION["mean_cbs_cost"] - 1.0,
            "source": TED_REPRODUCTION["source"]}
    one = "p10-L1-geometric"
    if one in table:
        ref = TED_REPRODUCTION[one]
        out.setdefault("ted_reproduction", {})[one] = {
            "bs_cost": table[one]["bs_cost"], "cbs_cost": table[one]["cbs_cost"],
            "published_bs_cost": ref["bs_cost"], "published_cbs_cost": ref["cbs_cost"],
            "bs_relative_difference": table[one]["bs_cost"] / ref["bs_cost"] - 1.0,
            "cbs_relative_difference": table[one]["cbs_cost"] / ref["cbs_cost"] - 1.0}
    same = [iid for iid, r in per_instance.items() if "ted_levels" in r
            and r["tuned"]["base_stock"]["level"] == r["ted_levels"]["base_stock"]
            and r["tuned"]["capped_base_stock"] == r["ted_levels"]["capped_base_stock"]]
    out["levels_as_ted"] = {"instances": len(same), "of": sum("ted_levels" in r for r in per_instance.values()),
                            "differ": sorted(set(per_instance) - set(same))}
    return out


def _plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    per = result["per_instance"]
    ids = list(per)
    x = np.arange(len(ids))
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5))
    ax = axes[0]
    for j, (rule, mark) in enumerate((("base_stock", "o"), ("capped_base_stock", "s"), ("constant_order", "^"),
                                      ("myopic", "v"))):
        ax.plot(x + (j - 1.5) * 0.12, [per[i]["long_run_cost"][rule]["mean"] for i in ids], mark, label=rule)
    ax.set_xticks(x, ids, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("long-run cost per period")
    ax.set_title("known parameters: rules tuned with the true demand (1000 x 5000 periods after 100)")
    ax.legend(fontsize=8)
    ax = axes[1]
    horizons = list(next(iter(per.values()))["cold_start_profit"])
    for j, (key, mark) in enumerate((("online_rule", "o"), ("cbs_true", "s"))):
        for k, t in enumerate(horizons):
            rows = [per[i]["cold_start_profit"][t] for i in ids]
            ok = [r["published_online"] is not None for r in rows]
            gap = [r[key] - r["published_online"] if o else np.nan for r, o in zip(rows, ok)]
            err = [Z95 * r[key + "_se"] for r in rows]
            ax.errorbar(x + (k - 1.5) * 0.09 + j * 0.04, gap, yerr=err, fmt=mark, ms=3, lw=0.8,
                        color=f"C{j}", alpha=0.4 + 0.15 * k, label=f"{key}, T = {t}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(x, ids, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("profit - best published online")
    ax.set_title("cold start, unknown demand: mean profit over the first T periods minus Lyu et al.'s best (TED Table 2)")
    ax.legend(fontsize=6, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_lost_sales(out_dir: str | Path, exp: LostSalesExperiment | None = None) -> dict[str, Any]:
    """Every instance of the protocol (resuming from out_dir/instances/); writes lost-sales.json and .png."""
    t0 = time.perf_counter()
    exp = exp or LostSalesExperiment()
    out = Path(out_dir)
    parts = out / "instances"
    parts.mkdir(parents=True, exist_ok=True)
    protocol = {k: v for k, v in asdict(exp).items()}
    per = {}
    order = list(INSTANCES)
    for iid in exp.instances:
        part = parts / f"{iid}.json"
        if part.exists():
            saved = json.loads(part.read_text())
            if saved.get("protocol") == json.loads(json.dumps(protocol)):
                per[iid] = saved["result"]
                continue
        res = _instance_result(instance(iid), exp, order.index(iid))
        part.write_text(json.dumps({"protocol": protocol, "result": res}, separators=(",", ":")))
        per[iid] = res
    result = {"experiment": "lost-sales", "protocol": protocol, "published_source": PUBLISHED_SOURCE,
              "per_instance": per, "summary": summary(per)}
    if exp.zipkin_check:
        result["zipkin_2008"] = _zipkin(exp)
    result["wall_seconds"] = time.perf_counter() - t0
    write_result(out, result, lambda p: _plot(result, p))
    return result


def markdown_tables(result: dict[str, Any]) -> str:
    """The tables of docs/results.md's lost-sales section, from a result: long-run costs with known parameters
    (and the TED reproduction's levels), then cold-start profits against the best published online method."""
    per = result["per_instance"]
    out = ["| instance | BS (S) | CBS (S, r) | constant order (r) | myopic | TED's levels BS; CBS |",
           "|---|---|---|---|---|---|"]
    for iid, r in per.items():
        c, t = r["long_run_cost"], r["tuned"]
        ted = r.get("ted_levels")
        out.append(f"| {iid} | {c['base_stock']['mean']:.3f} ({t['base_stock']['level']}) | "
                   f"{c['capped_base_stock']['mean']:.3f} ({t['capped_base_stock']['level']}, "
                   f"{t['capped_base_stock']['cap']}) | {c['constant_order']['mean']:.3f} "
                   f"({t['constant_order']['order']}) | {c['myopic']['mean']:.3f} | "
                   + (f"{ted['base_stock']}; {ted['capped_base_stock']['level']}, {ted['capped_base_stock']['cap']}"
                      if ted else "") + " |")
    out += ["", "| instance | T | online rule (se) | best published online | online - CBS true (se) | CBS true | "
                "BS true | GC-LSN-E (TED) |", "|---|---|---|---|---|---|---|---|"]
    for iid, r in per.items():
        for t, row in r["cold_start_profit"].items():
            pub = "" if row["published_online"] is None else f"{row['published_online']:.1f}"
            gc = "" if row["published_gc_lsn_e"] is None else f"{row['published_gc_lsn_e']:.1f}"
            out.append(f"| {iid} | {t} | {row['online_rule']:.2f} ({row['online_rule_se']:.2f}) | {pub} | "
                       f"{row['online_minus_cbs']:+.3f} ({row['online_minus_cbs_se']:.3f}) | {row['cbs_true']:.2f} | "
                       f"{row['bs_true']:.2f} | {gc} |")
    return "\n".join(out)
