"""`cogol reproduce lost-sales-offline`: the paper's own setting on the lost-sales benchmark.

Before deployment the agent gets the target's first `offline_periods` periods of sales: what the warehouse
recorded under its ordinary rule (the env's base-stock recorder, a newsvendor level from a normal approximation,
`lost_sales_env.recording_levels`), so censored wherever it stocked out. That is the paper's offline situation
data: it costs no agent and needs no training on the target. Then each row runs from a cold start (no stock,
nothing in transit) on the same evaluation demand (common random numbers), and its mean profit per period over
the first T periods is compared, paired per trajectory:

- `hindsight-offline`: the committed hindsight policy of `lost-sales-learned` (trained once over the problem
  family, not retrained), its censored-sales statistics and COGOL's belief b = q(z | offline sales) first fed
  the offline record (`HindsightPolicy.update_belief`), as the paper's belief is inferred from the target's
  offline situations;
- `hindsight-cold`: the same policy without them;
- `cbs-offline`: capped base-stock tuned once, before deployment, on the Kaplan-Meier estimate of the same
  offline sales (`online_cbs.tune_cbs_under` from its newsvendor start), then fixed: what an OR team would do
  with the same 100 periods;
- `online-offline`: the online KM-CBS rule whose estimate starts from the offline record (tuned before the first
  order, then re-tuned on its schedule): the same information plus learning on the way;
- `cbs-true`: CBS with the true demand distribution (the committed lyu16 levels): the reference with more
  information.

Relabelling, the paper's other use of offline data, needs a learner trained on transitions of training
environments (the SAC rows); the hindsight learner trains on simulated problems of the whole family, so here the
offline record enters through the belief and the statistics only.

The claims, fixed with this protocol before any of its runs: hindsight-offline - cbs-offline > 0 and
hindsight-offline - online-offline >= 0 and hindsight-offline - hindsight-cold > 0, each at every T, paired over
the 16 instances (`paired_difference`: one mean difference per instance); per instance the paired standard errors
over the trajectories are in the result.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cogol_ros.envs.lost_sales_env import recorded_situations, z_of
from cogol_ros.inventory.kaplan_meier import KaplanMeier
from cogol_ros.inventory.lost_sales_benchmark import INSTANCES, PUBLISHED_ONLINE, Instance, instance
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, run_lanes
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, retune_rows, run_online_cbs
from lab.reproduce.results import write_result

ROWS = ("hindsight-offline", "hindsight-cold", "cbs-offline", "online-offline", "cbs-true")
PAIRS = (("hindsight-offline", "cbs-offline"), ("hindsight-offline", "online-offline"),
         ("hindsight-offline", "hindsight-cold"), ("online-offline", "cbs-offline"))
"""The paired comparisons reported (the first three are the claims)."""


@dataclass
class LostSalesOfflineExperiment:
    """The protocol (every choice fixed before its first run)."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {"lyu16-offline100": {}}
    BASE: ClassVar[str] = "lyu16-offline100"
    HEADLINE: ClassVar[str] = "lyu16-offline100"

    offline_periods: int = 100
    """The paper's setting: the target's first 100 periods of sales."""
    trajectories: int = 300
    """Per instance (1000 in lyu16; 300 keeps the online rule's re-tuning within a session on 2 cores)."""
    horizons: tuple[int, ...] = (200, 500, 1000, 2000)
    policy: str = "cogol_ros/assets/lost_sales_hindsight.safetensors"
    """The hindsight row's one training run of lost-sales-learned, as shipped (`lab/scripts/ship_checkpoints.py
    --lost-sales` copies it; the run folder itself is not committed); relative to the repository."""
    rules_dir: str = "lab/results/lost-sales/lyu16"
    """The committed lyu16 result: CBS's true-parameter levels per instance."""
    instances: tuple[str, ...] = tuple(INSTANCES)
    online: OnlineCBSConfig = OnlineCBSConfig()
    seed: int = 19_004
    version: str = "lyu16-offline100"

    def __post_init__(self):
        self.horizons, self.instances = tuple(int(h) for h in self.horizons), tuple(self.instances)
        if isinstance(self.online, dict):
            self.online = OnlineCBSConfig(**self.online)
        for i in self.instances:
            instance(i)
        if self.offline_periods < 1 or self.trajectories < 2 or not self.horizons:
            raise ValueError("lost-sales-offline: offline_periods >= 1, trajectories >= 2 and some horizons needed")


def demand_matrices(inst: Instance, exp: LostSalesOfflineExperiment) -> tuple[np.ndarray, np.ndarray]:
    """(offline demand (N, H), evaluation demand (N, max T)) of an instance, from their own generators."""
    index = list(INSTANCES).index(inst.id)
    offline, evaluation = (np.random.default_rng(s) for s in np.random.SeedSequence([exp.seed, index]).spawn(2))
    return (inst.demand.sample((exp.trajectories, exp.offline_periods), offline),
            inst.demand.sample((exp.trajectories, max(exp.horizons)), evaluation))


def recorded_sales(inst: Instance, demand: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the warehouse recorded over the offline periods under the base-stock recorder, from a cold start
    (`lost_sales_env.recorded_situations`): (sales (N, H), stock-out flags (N, H), the situations c_1 .. c_{H+1}
    (N, H + 1, 4) an agent would have seen: c_1 the empty shelf's, then each period's sales, flag and the cycle)."""
    n = len(demand)
    z = np.tile(np.asarray(z_of(inst.demand), dtype=np.float64), (n, 1))
    lead, pen, hold = (np.full(n, v) for v in (inst.lead_time, inst.penalty, inst.holding))
    situations = recorded_situations(z, demand, lead.astype(np.int64), pen, hold)
    return situations[:, 1:, 0].astype(np.int64), situations[:, 1:, 1] > 0.5, situations


def cbs_from_history(inst: Instance, sales: np.ndarray, flags: np.ndarray, cfg: OnlineCBSConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Per trajectory, CBS (S, r) tuned once on the Kaplan-Meier estimate of its recorded sales: the online rule's
    first tuning (`online_cbs.retune_rows`: a newsvendor start, then `first_rounds` stencil rounds); the prior's
    CBS where fewer than `min_events` sales were uncensored."""
    n = len(sales)
    km = KaplanMeier(n, cfg.support)
    for j in range(sales.shape[1]):
        km.add(sales[:, j], flags[:, j])
    level = np.full(n, int(round((inst.lead_time + 1) * cfg.initial_demand)), dtype=np.int64)
    cap = np.full(n, int(round(cfg.initial_demand)), dtype=np.int64)
    retune_rows(km, np.arange(n), level, cap, np.zeros(n, dtype=bool), inst.lead_time, inst.holding, inst.penalty,
                cfg, np.random.default_rng(cfg.seed))
    return level, cap


def _cbs_profits(demand: np.ndarray, inst: Instance, level, cap, horizons) -> dict[int, np.ndarray]:
    """Per trajectory mean profit over the first T periods of CBS with per-trajectory (or one) level and cap."""
    n = len(demand)
    level = np.broadcast_to(np.asarray(level, dtype=np.int64), (n,)).reshape(1, n)
    cap = np.broadcast_to(np.asarray(cap, dtype=np.int64), (n,)).reshape(1, n)
    run = run_lanes(np.ascontiguousarray(demand.T), inst.lead_time, inst.holding, inst.penalty, level, cap, 0,
                    horizons)
    return {h: run.profit_prefix[h][0] for h in horizons}


def evaluate_instance(inst: Instance, exp: LostSalesOfflineExperiment, policy) -> dict[str, Any]:
    """Every row on one instance: per T, each row's mean and se, each pair's paired mean difference and se."""
    from lab.reproduce.lost_sales_learned import run_policy

    offline, demand = demand_matrices(inst, exp)
    sales, flags, situations = recorded_sales(inst, offline)
    tuned = json.loads((Path(exp.rules_dir) / "instances" / f"{inst.id}.json").read_text())["result"]["tuned"]
    kw = {"observation": "censored"}
    level, cap = cbs_from_history(inst, sales, flags, exp.online)
    profits = {
        "hindsight-offline": run_policy(policy, inst, demand, kw, exp.horizons, history=situations)["profit_prefix"],
        "hindsight-cold": run_policy(policy, inst, demand, kw, exp.horizons)["profit_prefix"],
        "cbs-offline": _cbs_profits(demand, inst, level, cap, exp.horizons),
        "online-offline": run_online_cbs(demand, inst.lead_time, inst.holding, inst.penalty, exp.horizons, exp.online,
                                         history=(sales, flags)).profit_prefix,
        "cbs-true": _cbs_profits(demand, inst, tuned["capped_base_stock"]["level"], tuned["capped_base_stock"]["cap"],
                                 exp.horizons),
    }
    out: dict[str, Any] = {"offline": {"stockout_share": float(flags.mean()), "mean_sales": float(sales.mean()),
                                       "cbs_level_median": float(np.median(level)), "cbs_cap_median": float(np.median(cap))},
                           "profit": {}}
    for h in exp.horizons:
        cell: dict[str, Any] = {"published_online": PUBLISHED_ONLINE[inst.id].get(h)}
        for row in ROWS:
            x = profits[row][h]
            cell[row], cell[row + "_se"] = float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)))
        for a, b in PAIRS:
            d = profits[a][h] - profits[b][h]
            cell[f"{a}-{b}"], cell[f"{a}-{b}_se"] = float(d.mean()), float(d.std(ddof=1) / np.sqrt(len(d)))
        out["profit"][str(h)] = cell
    return out


def summary(per_instance: dict[str, dict[str, Any]], exp: LostSalesOfflineExperiment) -> dict[str, Any]:
    """Per pair and T, `paired_difference` over the instances (each instance one pair of means)."""
    from cogol_ros.analysis.stats import paired_difference

    ids = [i for i in exp.instances if i in per_instance]
    out: dict[str, Any] = {"instances": len(ids), "paired_over_instances": {}}
    if len(ids) < 2:
        return out
    for a, b in PAIRS:
        out["paired_over_instances"][f"{a}-{b}"] = {
            str(h): paired_difference([per_instance[i]["profit"][str(h)][a] for i in ids],
                                      [per_instance[i]["profit"][str(h)][b] for i in ids]) for h in exp.horizons}
    out["mean_profit"] = {row: {str(h): float(np.mean([per_instance[i]["profit"][str(h)][row] for i in ids]))
                                for h in exp.horizons} for row in ROWS}
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    """Per T, each pair's mean difference over the instances with its t interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = result["summary"].get("paired_over_instances", {})
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (name, per_t) in enumerate(pairs.items()):
        hs = sorted(per_t, key=int)
        x = np.arange(len(hs)) + 0.15 * (k - len(pairs) / 2)
        mean = np.array([per_t[h]["mean"] for h in hs])
        lo, hi = (np.array([per_t[h]["ci95"][j] for h in hs]) for j in (0, 1))
        ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="o", capsize=3, label=name)
        ax.set_xticks(np.arange(len(hs)), [f"T = {h}" for h in hs])
    ax.axhline(0, color="k", lw=0.6)
    ax.set(ylabel="profit per period, difference", title="lost sales, 100 offline periods: paired over the 16 "
                                                         "instances (95% t interval)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_lost_sales_offline(out_dir: str | Path, exp: LostSalesOfflineExperiment | None = None) -> dict[str, Any]:
    """Score every instance (resuming: each instance's result is kept under out_dir/instances/, with the
    protocol it was scored under), then write lost-sales-offline.json and its plot."""
    from cogol_ros.inventory.hindsight_po import HindsightPolicy

    t0 = time.perf_counter()
    exp = exp or LostSalesOfflineExperiment()
    out = Path(out_dir)
    protocol = json.loads(json.dumps(asdict(exp), default=list))
    root = Path(__file__).resolve().parents[2]
    policy = HindsightPolicy.load(exp.policy if Path(exp.policy).exists() else root / exp.policy)
    per_instance = {}
    for iid in exp.instances:
        part = out / "instances" / f"{iid}.json"
        if part.exists() and json.loads(part.read_text()).get("protocol") == protocol:
            per_instance[iid] = json.loads(part.read_text())["result"]
            continue
        t1 = time.perf_counter()
        per_instance[iid] = evaluate_instance(instance(iid), exp, policy)
        per_instance[iid]["wall_seconds"] = time.perf_counter() - t1
        part.parent.mkdir(parents=True, exist_ok=True)
        part.write_text(json.dumps({"protocol": protocol, "result": per_instance[iid]}, separators=(",", ":")))
    result = {"experiment": "lost-sales-offline", "protocol": protocol, "per_instance": per_instance,
              "summary": summary(per_instance, exp), "wall_seconds": time.perf_counter() - t0}
    write_result(out, result, lambda p: plot(result, p))
    return result


def markdown_table(result: dict[str, Any]) -> str:
    """docs/results.md's table: per pair and T, the mean difference over the instances and its 95% t interval."""
    pairs = result["summary"].get("paired_over_instances", {})
    hs = sorted(next(iter(pairs.values())), key=int) if pairs else []
    lines = ["| comparison | " + " | ".join(f"T = {h}" for h in hs) + " |", "|---|" + "---|" * len(hs)]
    for name, per_t in pairs.items():
        lines.append(f"| {name} | " + " | ".join(f"{per_t[h]['mean']:+.3f} [{per_t[h]['ci95'][0]:+.3f}, "
                                                   f"{per_t[h]['ci95'][1]:+.3f}]" for h in hs) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the protocol into --out (default lab/results/lost-sales-offline/lyu16-offline100), resuming."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m lab.reproduce.lost_sales_offline", description=main.__doc__)
    ap.add_argument("--out", default="lab/results/lost-sales-offline/lyu16-offline100")
    a = ap.parse_args(argv)
    print(markdown_table(run_lost_sales_offline(a.out)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
