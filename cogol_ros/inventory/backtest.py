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
from scipy import stats

from cogol_ros.envs.csmdp import ReplaySource
from cogol_ros.envs.inventory import Z_TRAIN, InventoryVec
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
    if env_kwargs.get("model", "seasonal") != "seasonal":
        raise ValueError(f"backtest: replays the seasonal warehouse's demand; model={env_kwargs['model']} is not "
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


def paired(diff: np.ndarray) -> dict[str, Any]:
    """Mean, standard error, 95% t interval and sign counts of per-window differences."""
    d = np.asarray(diff, dtype=np.float64)
    mean = float(d.mean())
    if len(d) < 2:
        return {"mean": mean, "se": None, "ci95": None, "windows_better": int((d > 0).sum()),
                "windows_worse": int((d < 0).sum())}
    se = float(d.std(ddof=1) / np.sqrt(len(d)))
    half = float(stats.t.ppf(0.975, len(d) - 1) * se)
    return {"mean": mean, "se": se, "ci95": [mean - half, mean + half], "windows_better": int((d > 0).sum()),
            "windows_worse": int((d < 0).sum())}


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
    runs = {}
    for name, p in policies.items():
        profit, kpi = replay(p, sequences, kwargs[name], seed)
        runs[name] = Replay(name, profit, kpi)
    k = runs[first].kpi.num_skus
    skus = tuple(skus) if skus else tuple(f"demand_{j}" for j in range(k))
    if len(skus) != k:
        raise ValueError(f"backtest: {len(skus)} SKU names for {k} SKUs")
    seqs = np.asarray(sequences)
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
    b = sub.add_parser("backtest", help="replay a converted history through each policy and rule file, paired, "
                                        "with KPIs per SKU")
    b.add_argument("history", help="a converted history (.npz or .csv of cogol situations from-history)")
    b.add_argument("policies", nargs="+", help="policy .safetensors and rule .json files; the first is the reference")
    b.add_argument("--sku", action="append", default=None, metavar="NAME",
                   help="the SKU of demand_j, in order (the names from-history printed); default demand_0 ...")
    b.add_argument("--seed", type=int, default=0, help="the initial stock's draw (the same for every policy)")
    b.add_argument("--json", default=None, help="write the result here")
    b.set_defaults(func=cmd_backtest)


def cmd_backtest(a) -> int:
    import json

    from cogol_ros import data
    from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file

    hist = data.load(a.history)
    policies = {}
    for path in a.policies:
        if is_agent_file(path):
            policy = load_agent_file(path)
        else:
            from cogol_ros.learn.policy import Policy

            policy = Policy.load(path)
        if policy.meta.get("env") != "inventory":
            raise ValueError(f"{path}: a policy for env {policy.meta.get('env')!r}; a backtest replays inventory")
        if policy.meta.get("env_kwargs", {}).get("model", "seasonal") != "seasonal":
            raise ValueError(f"{path}: a policy of the {policy.meta['env_kwargs']['model']} model; a backtest replays "
                             "the seasonal warehouse's demand histories")
        policies[label(path, set(policies))] = policy
    result = backtest(policies, hist.sequences, tuple(a.sku) if a.sku else None, a.seed)
    result["history"] = str(a.history)
    result["files"] = dict(zip(policies, map(str, a.policies)))
    print(table(result))
    if a.json:
        from pathlib import Path

        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {a.json}")
    return 0
