"""Backtesting on a warehouse's own history: what each policy and rule would have done, window by window.

`cogol backtest HISTORY POLICY_OR_RULE ...` takes a converted history (`cogol situations from-history`: .npz
or .csv, M windows of T days of demand_j and the calendar) and replays every window through the inventory
env once per policy or rule file, offline. Demand does not depend on the orders, so the replay is exact
(where the history's quantities are demand: a file whose stock-out days were marked carries lower bounds
there, which the conversion warned of). Every policy meets the same windows and the same initial stock (one
seed: the env's initial stock draw, as in `base_stock.evaluate_on_history`), so their differences are paired
per window: the first file given is the reference (a warehouse's current rule), and each other's profit minus
its profit gets a mean, a standard error, a 95% t interval and the count of windows it won. KPIs
(`cogol_ros.inventory.kpi`) are reported per SKU, pooled over the windows.

The policies must agree on what makes the replay the same warehouse: the SKUs, the lead time, the order cap
and the economics (their files' env_kwargs other than the action mode); otherwise the comparison is refused.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.envs import resolve_env
from cogol_ros.envs.csmdp import ReplaySource
from cogol_ros.envs.inventory import Z_TRAIN, InventoryVec
from cogol_ros.inventory.history_replay import paired
from cogol_ros.inventory.kpi import InventoryKPI

ACTION_KWARGS = ("action", "forecast_alpha", "base_cover")
"""env_kwargs that say how a policy acts, not which warehouse it is: they may differ between compared files."""


@dataclass(frozen=True)
class Replay:
    """One policy over every window of a history."""

    name: str
    profit: np.ndarray
    """(M,) total profit of each window."""
    kpi: InventoryKPI


def _warehouse(env_kwargs: dict) -> dict:
    return {k: v for k, v in env_kwargs.items() if k not in ACTION_KWARGS}


def replay(policy, sequences: np.ndarray, env_kwargs: dict, seed: int = 0) -> tuple[np.ndarray, InventoryKPI]:
    """Replay every window (M, T, dc) with `policy` (one stream per window): the windows' profits and KPIs."""
    seqs = np.asarray(sequences, dtype=np.float64)
    if seqs.ndim != 3 or len(seqs) == 0:
        raise ValueError(f"backtest: expected (M, T, dc) windows, got shape {seqs.shape}")
    name, env_kwargs = resolve_env("inventory", env_kwargs)  # an old spelling's model= names the env
    if name != "inventory":
        raise ValueError(f"backtest: replays the seasonal warehouse's demand; the {name} env is not "
                         "supported (censored sales are not demand)")
    # z only names the process the replay replaces (as in base_stock.evaluate_on_history: the same initial stock)
    env = InventoryVec(num_envs=len(seqs), z=np.array(Z_TRAIN[0]), autoreset=False, episode_length=seqs.shape[1],
                       **env_kwargs)
    if seqs.shape[2] != env.spec_.situation_dim:
        raise ValueError(f"backtest: the history has {seqs.shape[2]} channels, the policy's env "
                         f"{env.spec_.situation_dim} ({', '.join(env.spec_.situation_names)})")
    streams = policy.with_streams(len(seqs))
    obs, _ = env.reset(seed=seed, options={"situation_source": ReplaySource(seqs, end="hold")})
    streams.reset()
    profit = np.zeros(len(seqs))
    kpi = InventoryKPI(len(seqs), env.num_skus)
    for _ in range(seqs.shape[1]):
        obs, reward, _, _, info = env.step(streams.step(obs["state"], obs["situation"]))
        profit += reward
        kpi.add(info, obs["state"][:, :env.num_skus])
    return profit, kpi


def _per_sku(kpi: InventoryKPI, skus: tuple[str, ...]) -> dict[str, dict[str, float]]:
    u, days = kpi.units, max(kpi.days, 1) * kpi.num_streams
    out = {}
    for j, sku in enumerate(skus):
        demand, sales = u["demand"][:, j].sum(), u["sales"][:, j].sum()
        out[sku] = {"fill_rate": float(sales / demand) if demand > 0 else 1.0,
                    "cycle_service_level": float(1.0 - u["days_with_loss"][:, j].sum() / days),
                    "mean_on_hand": float(u["on_hand"][:, j].sum() / days),
                    "lost_units": float(u["lost_units"][:, j].sum()), "demand": float(demand),
                    "ordered": float(u["ordered"][:, j].sum())}
    return out


def _one_sku_each(seqs: np.ndarray) -> np.ndarray:
    """(M, T, k + 2) windows of k SKUs -> (k M, T, 3): each SKU's demand with the calendar, SKU-major."""
    k = seqs.shape[2] - 2
    return np.concatenate([seqs[:, :, [j, k, k + 1]] for j in range(k)])


def _merged(profit: np.ndarray, kpi: InventoryKPI, k: int) -> tuple[np.ndarray, InventoryKPI]:
    """The (k M,) window profits and KPIs of `_one_sku_each`'s windows as M windows of k SKUs."""
    m = len(profit) // k
    out = InventoryKPI(m, k)
    out.days = kpi.days
    out.units = {key: v.reshape(k, m).T.copy() for key, v in kpi.units.items()}
    out.money = {key: v.reshape(k, m).sum(0) for key, v in kpi.money.items()}
    return profit.reshape(k, m).sum(0), out


def backtest(policies: dict[str, Any], sequences: np.ndarray, skus: tuple[str, ...] | None = None,
             seed: int = 0) -> dict[str, Any]:
    """Every policy (name -> a loaded policy or rule; the first is the reference) over every window."""
    if not policies:
        raise ValueError("backtest: give at least one policy or rule")
    kwargs = {name: dict(p.meta.get("env_kwargs") or {}) for name, p in policies.items()}
    first = next(iter(policies))
    for name, kw in kwargs.items():
        if _warehouse(kw) != _warehouse(kwargs[first]):
            raise ValueError(f"backtest: {name} is for another warehouse than {first} ({_warehouse(kw)} against "
                             f"{_warehouse(kwargs[first])}): a paired replay needs the same SKUs, lead time, "
                             "order cap and costs")
    seqs = np.asarray(sequences, dtype=np.float64)
    k = seqs.shape[2] - 2 if seqs.ndim == 3 else 1
    # a k-SKU history and 1-SKU policies (the seasonal files, rules and learners alike): each SKU's windows are
    # replayed as a warehouse of its own, then summed per window (SKUs share nothing but the calendar)
    split = k > 1 and all(int(kw.get("num_skus", 1)) == 1 for kw in kwargs.values())
    runs = {}
    for name, p in policies.items():
        if split:
            profit, kpi = _merged(*replay(p, _one_sku_each(seqs), kwargs[name], seed), k)
        else:
            profit, kpi = replay(p, sequences, kwargs[name], seed)
        runs[name] = Replay(name, profit, kpi)
    k = runs[first].kpi.num_skus
    skus = tuple(skus) if skus else tuple(f"demand_{j}" for j in range(k))
    if len(skus) != k:
        raise ValueError(f"backtest: {len(skus)} SKU names for {k} SKUs")
    out = {"windows": int(seqs.shape[0]), "days_per_window": int(seqs.shape[1]), "seed": seed, "reference": first,
           "skus": list(skus), "policies": {}}
    for name, r in runs.items():
        out["policies"][name] = {
            "algo": getattr(policies[name], "algo", name), "env_kwargs": kwargs[name],
            "profit_per_window": r.profit.tolist(), "mean_profit": float(r.profit.mean()),
            "per_sku": _per_sku(r.kpi, skus),
            "paired_vs_reference": None if name == first else paired(r.profit - runs[first].profit)}
    return out


def table(result: dict[str, Any]) -> str:
    """The backtest as text: per policy the mean profit per window and its paired difference with the reference,
    then per SKU fill rate, cycle service level and mean on hand."""
    ref = result["reference"]
    lines = [f"{result['windows']} windows x {result['days_per_window']} days, paired against {ref}:",
             f"{'policy':>28} {'profit/window':>14} {'- reference':>12} {'95% interval':>22} {'windows won':>12}"]
    for name, r in result["policies"].items():
        p = r["paired_vs_reference"]
        if p is None:
            lines.append(f"{name:>28} {r['mean_profit']:14.2f} {'(reference)':>12}")
            continue
        ci = "" if p["ci95"] is None else f"[{p['ci95'][0]:+.2f}, {p['ci95'][1]:+.2f}]"
        lines.append(f"{name:>28} {r['mean_profit']:14.2f} {p['mean']:+12.2f} {ci:>22} "
                     f"{p['windows_better']:>5} of {result['windows']}")
    lines.append(f"{'policy':>28} {'SKU':>14} {'fill rate':>10} {'cycle svc':>10} {'on hand':>10}")
    for name, r in result["policies"].items():
        for sku, k in r["per_sku"].items():
            lines.append(f"{name:>28} {sku:>14} {k['fill_rate']:10.3f} {k['cycle_service_level']:10.3f} "
                         f"{k['mean_on_hand']:10.1f}")
    return "\n".join(lines)


def label(path: str | Path, taken: set[str]) -> str:
    """A policy's name in the result: its file's stem, made unique."""
    stem = Path(path).stem
    name, i = stem, 2
    while name in taken:
        name, i = f"{stem}-{i}", i + 1
    return name


# -- `cogol backtest` ---------------------------------------------------------------------------------------

def add_parser(sub) -> None:
    """The `backtest` verb on the CLI's subparsers."""
    from cogol_ros.inventory.history_replay import Economics

    e = Economics()
    b = sub.add_parser("backtest", help="replay a history through each policy and rule file, paired, with KPIs "
                                        "per SKU")
    b.add_argument("history", help="a warehouse's raw history (.csv with date, SKU, quantity and optionally a "
                                   "stock-out or on-hand column, as from-history reads it), or a converted one "
                                   "(.npz or .csv of cogol situations from-history)")
    b.add_argument("policies", nargs="+", help="policy .safetensors and rule .json files; the first is the reference")
    b.add_argument("--sku", action="append", default=None, metavar="NAME",
                   help="SKUs to take (raw history; default all), or the names of demand_j (converted history)")
    b.add_argument("--lead-time", type=int, default=None,
                   help=f"days from order to shelf (lost-sales models; default {e.lead_time}; a seasonal model's "
                        "file fixes its own, which this must equal if given)")
    b.add_argument("--holding-cost", type=float, default=e.holding_cost,
                   help=f"cost per unit on hand at the end of a day (lost-sales models; default {e.holding_cost})")
    b.add_argument("--penalty", type=float, default=e.penalty,
                   help=f"cost per unit of demand lost (lost-sales models; default {e.penalty}: margin 0.4 + "
                        "goodwill 0.2)")
    b.add_argument("--warmup", type=int, default=e.warmup, help=f"days played before scoring (default {e.warmup})")
    b.add_argument("--stockout-column", default=None, help="raw history: a 1/0 column marking sold-out days")
    b.add_argument("--onhand-column", default=None, help="raw history: an on-hand column (0: the day sold out)")
    b.add_argument("--fill", default="error", help="raw history: days without a row: error, zero or previous")
    b.add_argument("--seed", type=int, default=0, help="the initial stock's draw (seasonal models; the same for "
                                                       "every policy)")
    b.add_argument("--json", default=None, help="write the result here")
    b.add_argument("--warehouse-column", default=None, metavar="NAME",
                   help="a company's history: every (warehouse, SKU) of this column and the SKU column is its own "
                        "series, run by each lost-sales policy (docs/fleet.md); KPIs per series, per warehouse and "
                        "in total")
    from cogol_ros.data.company import CompanyConfig

    b.add_argument("--sku-column", default=CompanyConfig().sku_column,
                   help=f"company history: the SKU column (default {CompanyConfig().sku_column})")
    b.add_argument("--strict", action="store_true",
                   help="company history: refuse the file at a series' bad row (default: exclude and report it)")
    b.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="company history: run the series' shards as Ray tasks on this cluster (auto: the one this "
                        "machine belongs to); the result equals the local run's")
    b.set_defaults(func=cmd_backtest)


KINDS = {"learned": "a policy checkpoint (.safetensors)", "rule": "a rule file (.json)"}


def _load(path: str):
    """(agent, kind, family) of a policy or rule file; family "lost_sales" or "seasonal"."""
    from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{path}: no such file (a policy .safetensors or a rule .json)")
    if p.suffix not in (".json", ".safetensors"):
        raise ValueError(f"{path}: not a policy or rule file; give {' or '.join(KINDS.values())}")
    if is_agent_file(path):
        agent = load_agent_file(path)
    else:
        from cogol_ros.learn.policy import Policy

        agent = Policy.load(path)
    if agent.meta.get("env") not in ("inventory", "lost_sales"):
        raise ValueError(f"{path}: a policy for env {agent.meta.get('env')!r}; a backtest replays lost_sales or "
                         "inventory (a lost-sales model or rule, or a seasonal warehouse's)")
    family = "lost_sales" if agent.meta["env"] == "lost_sales" else "seasonal"
    return agent, ("rule" if p.suffix == ".json" else "learned"), family


def _is_raw(path: str) -> bool:
    """A long-format history (a date column in its header) rather than a converted one."""
    if Path(path).suffix != ".csv":
        return False
    from cogol_ros.data.files import _csv_rows

    header, _ = _csv_rows(path)
    return "date" in [c.strip() for c in header]


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    """`summary.policies.<file name>.{profit_per_period, fill_rate, kind}` and `summary.paired.<file name>`."""
    return {"reference": result["reference"], "policies": {
        n: {"profit_per_period": r["profit_per_period"], "fill_rate": r["fill_rate"], "kind": r["kind"]}
        for n, r in result["policies"].items()},
        "paired": {n: r["paired_vs_reference"] for n, r in result["policies"].items() if n != result["reference"]}}


def lost_sales_backtest(policies: dict[str, Any], kinds: dict[str, str], history, econ) -> dict[str, Any]:
    """Every lost-sales policy over every SKU of a raw history (`data.history.DailyHistory`), paired."""
    from cogol_ros.inventory import history_replay as hr

    demand, imputed, rounded = hr.replay_demand(history.quantity, history.stockout)
    if demand.shape[1] <= econ.warmup:
        raise ValueError(f"backtest: the history has {demand.shape[1]} shared days, not more than --warmup "
                         f"{econ.warmup}")
    runs = {name: hr.replay(p, demand, econ) for name, p in policies.items()}
    first = next(iter(policies))
    out = {"plant": "lost_sales", "economics": {"lead_time": econ.lead_time, "holding_cost": econ.holding_cost,
                                                "penalty": econ.penalty, "warmup": econ.warmup},
           "skus": list(history.skus), "days": int(demand.shape[1]), "first_day": str(history.dates[0]),
           "last_day": str(history.dates[-1]), "stockout_days_imputed": imputed, "quantities_rounded": rounded,
           "reference": first, "policies": {}}
    for name, run in runs.items():
        k = hr.kpis(run, demand, history.skus, econ.warmup)
        out["policies"][name] = {"kind": kinds[name], "algo": getattr(policies[name], "algo", name), **k,
                                 "paired_vs_reference": None if name == first else hr.pair(run, runs[first], econ)}
    return out


def lost_sales_table(result: dict[str, Any]) -> str:
    e = result["economics"]
    lines = [f"{len(result['skus'])} SKU(s) x {result['days']} days ({result['first_day']}..{result['last_day']}), "
             f"lost-sales plant L={e['lead_time']} h={e['holding_cost']:g} p={e['penalty']:g}, scored after "
             f"{e['warmup']} days, paired against {result['reference']}:",
             f"{'policy':>28} {'kind':>8} {'profit/day':>12} {'fill rate':>10} {'- reference':>12} {'95% interval':>24}"]
    for name, r in result["policies"].items():
        p = r["paired_vs_reference"]
        ci = "" if p is None or p["ci95"] is None else f"[{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}]"
        diff = "(reference)" if p is None else f"{p['mean']:+.3f}"
        lines.append(f"{name:>28} {r['kind']:>8} {r['profit_per_period']:12.3f} {r['fill_rate']:10.3f} {diff:>12} "
                     f"{ci:>24}")
    lines.append(f"{'policy':>28} {'SKU':>14} {'profit/day':>12} {'fill rate':>10} {'on hand':>10} {'sold out':>9}")
    for name, r in result["policies"].items():
        for sku, k in r["per_sku"].items():
            lines.append(f"{name:>28} {sku:>14} {k['profit_per_period']:12.3f} {k['fill_rate']:10.3f} "
                         f"{k['mean_on_hand']:10.1f} {k['stockout_share']:9.3f}")
    if result["stockout_days_imputed"]:
        lines.append(f"{result['stockout_days_imputed']} sold-out day(s): their demand imputed from the censored "
                     "estimate (a lower bound replayed as demand would flatter short stock)")
    return "\n".join(lines)


def fleet_backtest(files: dict[str, str], policies: dict[str, Any], kinds: dict[str, str], company, econ,
                   ray: str | None = None, block: int | None = None) -> dict[str, Any]:
    """Every lost-sales policy over every series of a company's history (`data.company.CompanyHistory`), paired
    over the scored series against the first; locally in shards of whole blocks, or each shard a Ray task."""
    from cogol_ros.inventory import fleet

    block = block or fleet.DEFAULT_BLOCK
    _, imputed, rounded = fleet.fleet_demand(company)
    first = next(iter(policies))
    out = {"plant": "lost_sales_fleet", "economics": {"lead_time": econ.lead_time, "holding_cost": econ.holding_cost,
                                                      "penalty": econ.penalty, "warmup": econ.warmup},
           "series": company.num_series, "warehouses": list(company.warehouses), "days": company.days,
           "first_day": str(company.dates[0]), "last_day": str(company.dates[-1]),
           "joined": int((company.first_day > 0).sum()),
           "left": int(((company.last_day >= 0) & (company.last_day < company.days - 1)).sum()),
           "excluded": {f"{w}/{s}": msg for (w, s), msg in company.problems.items()},
           "stockout_days_imputed": imputed, "quantities_rounded": rounded, "block": block, "ray": ray,
           "reference": first, "policies": {}}
    import time

    sums, seconds = {}, {}
    for name, agent in policies.items():
        start = time.perf_counter()
        if ray:
            sums[name] = fleet.ray_series_sums(ray, files[name], company, econ, block)
        else:
            sums[name] = _local_sums(agent, company, econ, block)
        seconds[name] = time.perf_counter() - start
    scored = sums[first]["scored_days"] > 0
    for name, s in sums.items():
        k = fleet.kpis_from_sums(s, company)
        per_day = np.where(scored, s["profit"] / np.maximum(s["scored_days"], 1), 0.0)
        ref_day = np.where(scored, sums[first]["profit"] / np.maximum(sums[first]["scored_days"], 1), 0.0)
        pair = None
        if name != first and scored.any():
            pair = paired(per_day[scored] - ref_day[scored])
            pair["unit"] = "series"
            t, r = k["total"]["profit_per_day"], fleet.kpis_from_sums(sums[first], company)["total"]["profit_per_day"]
            pair["relative"] = float(t / r) if r != 0 else None
        out["policies"][name] = {"kind": kinds[name], "algo": getattr(policies[name], "algo", name),
                                 "profit_per_period": k["total"]["profit_per_day"],
                                 "fill_rate": k["total"]["fill_rate"],
                                 **k, "paired_vs_reference": pair, "seconds": seconds[name]}
    return out


LOCAL_SHARD_BLOCKS = 8
"""Blocks per shard of a local fleet backtest (bounds the memory of the per-day arrays; the result is the same)."""


def _local_sums(agent, company, econ, block: int) -> dict[str, np.ndarray]:
    from cogol_ros.inventory import fleet

    blocks = len(np.unique(company.index // block))
    parts = fleet.shard_blocks(company, block, -(-blocks // LOCAL_SHARD_BLOCKS))
    sums = []
    for p in parts:
        sub = company.subset(p)
        sums.append(fleet.series_sums(fleet.fleet_replay(agent, sub, econ, block=block), sub, econ))
    order = np.concatenate(parts)
    out = {}
    for k in fleet.SUMS:
        merged = np.concatenate([s[k] for s in sums])
        out[k] = np.empty_like(merged)
        out[k][order] = merged
    return out


def fleet_table(result: dict[str, Any]) -> str:
    e = result["economics"]
    lines = [f"{result['series']} series in {len(result['warehouses'])} warehouse(s) x {result['days']} days "
             f"({result['first_day']}..{result['last_day']}; {result['joined']} joined later, {result['left']} left "
             f"earlier, {len(result['excluded'])} excluded), lost-sales plant L={e['lead_time']} "
             f"h={e['holding_cost']:g} "
             f"p={e['penalty']:g}, each series scored after its first {e['warmup']} days, paired over series against "
             f"{result['reference']}:",
             f"{'policy':>28} {'kind':>8} {'profit/day':>12} {'fill rate':>10} {'lost units':>12} {'stock':>10} "
             f"{'- reference':>12} {'95% interval':>24}"]
    for name, r in result["policies"].items():
        t, p = r["total"], r["paired_vs_reference"]
        ci = "" if p is None or p["ci95"] is None else f"[{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}]"
        diff = "(reference)" if name == result["reference"] else ("" if p is None else f"{p['mean']:+.4f}")
        lines.append(f"{name:>28} {r['kind']:>8} {t['profit_per_day']:12.2f} {t['fill_rate']:10.3f} "
                     f"{t['lost_units']:12.0f} {t['stock_value']:10.0f} {diff:>12} {ci:>24} {r['seconds']:8.1f} s")
    lines.append(f"{'policy':>28} {'warehouse':>14} {'series':>7} {'profit/day':>12} {'fill rate':>10} {'stock':>10}")
    for name, r in result["policies"].items():
        for w, k in r["warehouses"].items():
            lines.append(f"{name:>28} {w:>14} {k['scored_series']:>7} {k['profit_per_day']:12.2f} "
                         f"{k['fill_rate']:10.3f} {k['stock_value']:10.0f}")
    for key, msg in list(result["excluded"].items())[:5]:
        lines.append(f"excluded {key}: {msg}")
    if len(result["excluded"]) > 5:
        lines.append(f"... and {len(result['excluded']) - 5} more excluded series (the JSON lists them all)")
    return "\n".join(lines)


def cmd_backtest(a) -> int:
    import json
    import sys
    import time

    from cogol_ros import data
    from cogol_ros.inventory.history_replay import Economics

    loaded = {}
    for path in a.policies:
        loaded[label(path, set(loaded))] = _load(path)
    families = {n: fam for n, (_, _, fam) in loaded.items()}
    if len(set(families.values())) > 1:
        raise ValueError("backtest: compare models of one plant at a time; got "
                         + ", ".join(f"{n}: {f}" for n, f in families.items())
                         + " (lost_sales: the lost-sales models and rules; seasonal: the seasonal warehouse's)")
    family = next(iter(families.values()))
    policies = {n: agent for n, (agent, _, _) in loaded.items()}
    kinds = {n: kind for n, (_, kind, _) in loaded.items()}
    if a.warehouse_column is not None:
        from cogol_ros.data.company import CompanyConfig, company_history

        if family != "lost_sales":
            raise ValueError("backtest --warehouse-column: a company's series run the lost-sales models and rules "
                             "(one policy for every series, any scale); got seasonal warehouse models")
        econ = Economics(lead_time=2 if a.lead_time is None else a.lead_time, holding_cost=a.holding_cost,
                         penalty=a.penalty, warmup=a.warmup)
        if any(kinds[n] == "learned" for n in policies):
            import torch

            # the learned model's batches are small (2,048 series x 12 inputs): a second torch thread costs more than
            # it gives (2 vs 9-35 ms a batch measured on this 2-core machine under load, docs/fleet.md)
            torch.set_num_threads(1)
        start = time.perf_counter()
        company = company_history(a.history, CompanyConfig(
            warehouse_column=a.warehouse_column, sku_column=a.sku_column, stockout_column=a.stockout_column,
            onhand_column=a.onhand_column, fill=a.fill, strict=a.strict))
        read_seconds = time.perf_counter() - start
        for warning in company.warnings:
            print(f"warning: {warning}", file=sys.stderr)
        result = fleet_backtest(dict(zip(policies, map(str, a.policies))), policies, kinds, company, econ, a.ray)
        result["read_seconds"] = read_seconds
        text = fleet_table(result)
        raw = None
    else:
        raw = _is_raw(a.history)
    if a.warehouse_column is not None:
        pass
    elif family == "lost_sales":
        if not raw:
            raise ValueError(f"{a.history}: a lost-sales backtest replays a raw history (.csv with date, SKU and "
                             "quantity columns, as from-history reads it)")
        econ = Economics(lead_time=2 if a.lead_time is None else a.lead_time, holding_cost=a.holding_cost,
                         penalty=a.penalty, warmup=a.warmup)
        hist = data.daily_history(a.history, data.HistoryConfig(
            skus=tuple(a.sku) if a.sku else None, stockout_column=a.stockout_column, onhand_column=a.onhand_column,
            fill=a.fill), min_days=econ.warmup + 1)
        result = lost_sales_backtest(policies, kinds, hist, econ)
        text = lost_sales_table(result)
    else:
        if raw:
            kw = dict(next(iter(policies.values())).meta.get("env_kwargs") or {})
            hist = data.from_history(a.history, "inventory", kw,
                                     data.HistoryConfig(skus=tuple(a.sku) if a.sku else None,
                                                        stockout_column=a.stockout_column,
                                                        onhand_column=a.onhand_column, fill=a.fill))
            sequences, skus = hist.data.sequences, hist.skus
        else:
            sequences, skus = data.load(a.history).sequences, (tuple(a.sku) if a.sku else None)
        for n, p in policies.items():
            lead = int((p.meta.get("env_kwargs") or {}).get("lead_time", 2))
            if a.lead_time is not None and a.lead_time != lead:
                raise ValueError(f"{n}: a seasonal warehouse model with lead time {lead}; --lead-time {a.lead_time} "
                                 "differs (its file fixes the plant it was trained for)")
        result = backtest(policies, sequences, skus, a.seed)
        for n, r in result["policies"].items():
            r["kind"] = kinds[n]
            r["profit_per_period"] = r["mean_profit"] / result["days_per_window"]
            demand = sum(k["demand"] for k in r["per_sku"].values())
            lost = sum(k["lost_units"] for k in r["per_sku"].values())
            r["fill_rate"] = float((demand - lost) / demand) if demand > 0 else 1.0
        result["plant"] = "seasonal"
        text = table(result)
    result["history"] = str(a.history)
    result["files"] = dict(zip(policies, map(str, a.policies)))
    result["summary"] = _summary(result)
    print(text)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(result, separators=(",", ":")))
        print(f"wrote {a.json}")
    return 0


# -- `cogol adapt` ------------------------------------------------------------------------------------------

def add_adapt_parser(sub) -> None:
    """The `adapt` verb: a shipped learned model fine-tuned on one warehouse's history, offline."""
    from cogol_ros.inventory.history_replay import Economics
    from cogol_ros.inventory.scaled_hindsight import AdaptConfig

    e, c = Economics(), AdaptConfig()
    b = sub.add_parser("adapt", help="fine-tune a learned lost-sales model on a warehouse's raw history (replayed "
                                     "through the known plant; no interaction), writing the adapted model")
    b.add_argument("history", help="a raw history (.csv: date, SKU, quantity, optionally a stock-out or on-hand "
                                   "column)")
    b.add_argument("model", help="a hindsight policy (.safetensors): the scale-free lost-sales one (kind "
                                 "scaled-hindsight-policy, e.g. cogol_ros/assets/lost_sales_scaled.safetensors) or the "
                                 "seasonal warehouse's (kind seasonal-hindsight-policy)")
    b.add_argument("--out", required=True, help="the adapted model's path (.safetensors)")
    b.add_argument("--sku", action="append", default=None, metavar="NAME", help="SKUs to take (default all)")
    b.add_argument("--lead-time", type=int, default=e.lead_time, help=f"days from order to shelf (default {e.lead_time})")
    b.add_argument("--holding-cost", type=float, default=e.holding_cost,
                   help=f"cost per unit on hand at the end of a day (default {e.holding_cost})")
    b.add_argument("--penalty", type=float, default=e.penalty, help=f"cost per unit lost (default {e.penalty})")
    b.add_argument("--until", default=None, metavar="YYYY-MM-DD",
                   help="use only the days up to this date (the rest stays for a backtest of the adapted model)")
    b.add_argument("--episodes", type=int, default=c.episodes, help=f"fine-tuning batches (default {c.episodes})")
    b.add_argument("--stockout-column", default=None)
    b.add_argument("--onhand-column", default=None)
    b.add_argument("--fill", default="error", help="days without a row: error, zero or previous")
    b.add_argument("--seed", type=int, default=c.seed)
    b.set_defaults(func=cmd_adapt)


ADAPTABLE = ("scaled-hindsight-policy", "seasonal-hindsight-policy")
"""The checkpoint kinds `cogol adapt` fine-tunes: the lost-sales learner's and the seasonal warehouse's."""


def _adapt_seasonal(a, demand: np.ndarray, dates, econ):
    """The seasonal warehouse's learner fine-tuned on the history through its plant, at --lead-time, with holding
    --holding-cost and goodwill --penalty minus the margin (price 1 - unit cost 0.6: the env's economics)."""
    from dataclasses import replace

    from cogol_ros.data.history import calendar_channels
    from cogol_ros.envs.inventory import calendar_day
    from cogol_ros.inventory.seasonal_hindsight import SeasonalHindsightPolicy, adapt as adapt_seasonal

    policy = SeasonalHindsightPolicy.load(a.model)
    margin = policy.economics.price - policy.economics.unit_cost
    if econ.penalty < margin or econ.lead_time < 1:
        raise ValueError(f"a seasonal warehouse model needs --lead-time >= 1 and --penalty >= its margin {margin:g} "
                         f"(the penalty is margin + goodwill); got {econ.lead_time} and {econ.penalty:g}")
    economics = replace(policy.economics, holding_cost=econ.holding_cost, lost_sales_cost=round(econ.penalty - margin, 12))
    policy = SeasonalHindsightPolicy.load(a.model, lead_time=econ.lead_time, config=economics)
    days = calendar_day(calendar_channels(dates))
    return adapt_seasonal(policy, demand, days, episodes=a.episodes, seed=a.seed)


def cmd_adapt(a) -> int:
    import datetime as dt

    from cogol_ros import data
    from cogol_ros.inventory.agent_files import checkpoint_kind
    from cogol_ros.inventory.history_replay import Economics, replay_demand
    from cogol_ros.inventory.scaled_hindsight import AdaptConfig, ScaledHindsightPolicy, adapt

    kind = checkpoint_kind(a.model) if Path(a.model).is_file() else None
    if kind not in ADAPTABLE:
        raise ValueError(f"{a.model}: adapt fine-tunes a hindsight policy (checkpoint kind {' or '.join(ADAPTABLE)}); "
                         f"got kind {kind if Path(a.model).is_file() else 'no file'!r}")
    if Path(a.out).suffix != ".safetensors":
        raise ValueError(f"--out {a.out}: the adapted model is a .safetensors checkpoint")
    econ = Economics(lead_time=a.lead_time, holding_cost=a.holding_cost, penalty=a.penalty)
    if a.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    hist = data.daily_history(a.history, data.HistoryConfig(
        skus=tuple(a.sku) if a.sku else None, stockout_column=a.stockout_column, onhand_column=a.onhand_column,
        fill=a.fill))
    q, flags = hist.quantity, hist.stockout
    if a.until is not None:
        try:
            until = dt.date.fromisoformat(a.until)
        except ValueError:
            raise ValueError(f"--until {a.until!r}: expected a date YYYY-MM-DD") from None
        keep = np.array([d <= until for d in hist.dates])
        if keep.sum() < 2:
            raise ValueError(f"--until {a.until}: the history has {int(keep.sum())} day(s) up to then; adapt needs 2")
        q, flags = q[keep], (None if flags is None else flags[keep])
    demand, imputed, _ = replay_demand(q, flags)
    if kind == "seasonal-hindsight-policy":
        adapted, costs = _adapt_seasonal(a, demand, [d for d, k in zip(hist.dates, keep) if k] if a.until else hist.dates,
                                         econ)
    else:
        policy = ScaledHindsightPolicy.load(a.model)
        adapted, costs = adapt(policy, demand, econ.lead_time, econ.penalty, econ.holding_cost,
                               AdaptConfig(episodes=a.episodes, seed=a.seed), progress=True)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    adapted.save(Path(a.out))
    print(f"adapted {a.model} on {len(hist.skus)} SKU(s) x {demand.shape[1]} days ({imputed} sold-out days imputed), "
          f"L={econ.lead_time} h={econ.holding_cost:g} p={econ.penalty:g}: cost per unit of mean demand "
          f"{costs[0]:.4f} -> {costs[-1]:.4f}; wrote {a.out}")
    return 0
