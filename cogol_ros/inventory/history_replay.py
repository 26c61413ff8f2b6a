"""A warehouse's raw history replayed through the lost-sales plant: what each lost-sales model or rule would have
done on every SKU, day by day, paired against a reference.

Demand is exogenous, so a recorded demand path is an exact simulator of any policy on it. Each SKU is one row of
`envs.lost_sales.LostSalesBatch` (lead time L, holding cost h per unit on hand at the end of a day, penalty p per
unit of demand lost; the order placed before the day's demand), from a cold start: no stock, nothing in transit,
no memory. A policy sees what it would see in a warehouse: its stock, its orders in transit, L, p and h, and each
day's sales with a stock-out flag, never the demand. The first `warmup` days are played but not scored (a
policy's estimate has to start somewhere).

Where the history marks sold-out days, their quantity is a lower bound: the replay's demand there is imputed
by `demand_estimate.CensoredDemand` run over the history (E[D | D >= sales] under its forecast), never the sales
themselves. Quantities are replayed as integer units (rounded; the count rounded is reported).

KPIs per SKU: profit per day (p x sales - h x on hand, the literature's form), fill rate, lost units, mean on
hand and the share of days that sold out. Paired differences against the reference are over SKUs (k >= 2) or,
for one SKU, over consecutive blocks of `block` scored days; the t interval is 95%.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from cogol_ros.envs.lost_sales import LEAD_TIME_LIMIT, LostSalesBatch
from cogol_ros.inventory.demand_estimate import CensoredDemand


@dataclass(frozen=True)
class Economics:
    """The replay plant's terms (defaults: the seasonal warehouse's, `envs.inventory.InventoryConfig`: a margin of
    0.4 plus a goodwill cost of 0.2 per unit lost, 0.05 per unit held a day, lead time 2 days)."""

    lead_time: int = 2
    holding_cost: float = 0.05
    penalty: float = 0.6
    warmup: int = 28
    """Days played before scoring starts."""
    block: int = 28
    """Days per block of a one-SKU paired comparison."""

    def __post_init__(self):
        if isinstance(self.lead_time, bool) or int(self.lead_time) != self.lead_time or not 0 <= self.lead_time <= LEAD_TIME_LIMIT:
            raise ValueError(f"--lead-time must be an integer in 0..{LEAD_TIME_LIMIT} (days), got {self.lead_time!r}")
        for name in ("holding_cost", "penalty"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be a finite number > 0, got {v!r}")
        if int(self.warmup) != self.warmup or self.warmup < 0:
            raise ValueError(f"--warmup must be an integer >= 0 (days), got {self.warmup!r}")
        if int(self.block) != self.block or self.block < 1:
            raise ValueError(f"--block must be an integer >= 1 (days), got {self.block!r}")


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


def replay_demand(quantity: np.ndarray, stockout: np.ndarray | None) -> tuple[np.ndarray, int, int]:
    """The replay's integer demand (k, D) from the history's (D, k) quantities: sold-out days imputed. Returns
    (demand, days imputed, values rounded)."""
    q = np.asarray(quantity, dtype=np.float64).T
    if q.ndim != 2 or q.shape[1] < 1 or not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"history replay: quantities must be finite, >= 0, (days, SKUs); got {np.shape(quantity)}")
    demand = q.copy()
    imputed = 0
    if stockout is not None:
        flags = np.asarray(stockout, dtype=bool).T
        if flags.shape != q.shape:
            raise ValueError(f"history replay: stock-out flags {flags.shape} do not match quantities {q.shape}")
        est = CensoredDemand(q.shape[0])
        for t in range(q.shape[1]):
            demand[:, t] = est.observe(q[:, t], flags[:, t])
        imputed = int(flags.sum())
    rounded = int(np.sum(demand != np.rint(demand)))
    return np.rint(demand).astype(np.int64), imputed, rounded


def _state(batch: LostSalesBatch, width: int, econ: Economics) -> np.ndarray:
    """The lost-sales env's state of every row: on hand, in transit padded to the agent's `width` slots, L, p, h."""
    transit = batch.in_transit()
    pad = np.zeros((batch.n, width))
    pad[:, :min(width, transit.shape[1])] = transit[:, :width]
    return np.column_stack([batch.onhand, pad, np.full(batch.n, econ.lead_time), np.full(batch.n, econ.penalty),
                            np.full(batch.n, econ.holding_cost)]).astype(np.float64)


def agent_lead_slots(agent) -> int:
    """How many periods of pipeline the agent's state holds (its max_lead_time)."""
    return int(agent.spec.state_dim) - 3


def replay(agent, demand: np.ndarray, econ: Economics, cycle: int = 1) -> dict[str, np.ndarray]:
    """One lost-sales agent (a rule or learned model with `step(state, situation)`) over every SKU's demand (k, D),
    from a cold start. Returns per-day arrays (k, D): profit, sales, lost, onhand, ordered, stockout."""
    d = np.asarray(demand)
    k, days = d.shape
    slots = agent_lead_slots(agent)
    if econ.lead_time > slots:
        raise ValueError(f"{getattr(agent, 'name', agent.meta.get('algo'))}: sees a pipeline of {slots} periods "
                         f"(its max_lead_time); --lead-time {econ.lead_time} is longer")
    streams = agent.with_streams(k)
    streams.reset()
    batch = LostSalesBatch(k, econ.lead_time, econ.penalty, econ.holding_cost, max_lead_time=max(econ.lead_time, 1))
    keys = ("profit", "sales", "lost", "onhand", "ordered", "stockout")
    out = {key: np.zeros((k, days)) for key in keys}
    situation = np.column_stack([np.zeros(k), np.ones(k), np.full(k, cycle), np.zeros(k)])
    for t in range(days):
        orders = np.asarray(streams.step(_state(batch, slots - 1, econ), situation), dtype=np.float64).reshape(k)
        if not np.all(np.isfinite(orders)) or np.any(orders < 0):
            raise ValueError(f"history replay: the agent ordered {orders} on day {t}")
        o = batch.step(np.rint(orders).astype(np.int64), d[:, t])
        for key in keys:
            out[key][:, t] = getattr(o, "ordered" if key == "ordered" else key)
        situation = np.column_stack([o.sales, o.stockout, np.full(k, cycle), np.full(k, (t + 1) % cycle)])
    return out


def kpis(run: dict[str, np.ndarray], demand: np.ndarray, skus: tuple[str, ...], warmup: int) -> dict[str, Any]:
    """Scored-day KPIs, per SKU and for the warehouse (profit per day summed over SKUs)."""
    s = slice(warmup, None)
    dem = np.asarray(demand)[:, s].sum(-1)
    per = {}
    for j, sku in enumerate(skus):
        per[sku] = {"profit_per_period": float(run["profit"][j, s].mean()),
                    "fill_rate": float(run["sales"][j, s].sum() / dem[j]) if dem[j] > 0 else 1.0,
                    "lost_units": float(run["lost"][j, s].sum()), "mean_on_hand": float(run["onhand"][j, s].mean()),
                    "stockout_share": float(run["stockout"][j, s].mean()), "demand": float(dem[j])}
    total = float(dem.sum())
    return {"profit_per_period": float(run["profit"][:, s].sum(0).mean()),
            "fill_rate": float(run["sales"][:, s].sum() / total) if total > 0 else 1.0,
            "lost_units": float(run["lost"][:, s].sum()), "mean_on_hand": float(run["onhand"][:, s].sum(0).mean()),
            "per_sku": per}


def pair(run: dict[str, np.ndarray], ref: dict[str, np.ndarray], econ: Economics) -> dict[str, Any]:
    """This policy's profit per day minus the reference's: over SKUs, or for one SKU over blocks of days."""
    a, b = run["profit"][:, econ.warmup:], ref["profit"][:, econ.warmup:]
    if a.shape[0] >= 2:
        out = paired(a.mean(-1) - b.mean(-1))
        out["unit"] = "sku"
        out["relative"] = float(a.sum(0).mean() / b.sum(0).mean()) if b.sum(0).mean() != 0 else None
        return out
    blocks = a.shape[1] // econ.block
    if blocks < 1:
        raise ValueError(f"history replay: {a.shape[1]} scored days, fewer than one block of {econ.block}")
    cut = blocks * econ.block
    diff = (a[0, :cut] - b[0, :cut]).reshape(blocks, econ.block).mean(-1)
    out = paired(diff)
    out["unit"] = f"block of {econ.block} days"
    out["relative"] = float(a.mean() / b.mean()) if b.mean() != 0 else None
    return out
