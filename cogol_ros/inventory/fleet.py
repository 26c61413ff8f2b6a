"""A company's series through one lost-sales policy: the fleet plant, the fleet agent and their offline replay
(docs/fleet.md).

Every (warehouse, SKU) series of a `data.company.CompanyHistory` is one row of `envs.lost_sales.LostSalesBatch`
under one `history_replay.Economics`, run by one shipped lost-sales agent (scale-free: the same file serves a slow
mover and a fast mover), with what `history_replay.replay` does for one warehouse's SKUs: a cold start, the
agent's state and situation layouts, integer orders, the sold-out days' demand imputed. What the fleet adds:

* Joining and leaving. A series is active from its first date to its last. On its first active day its plant row
  and its agent stream start cold (`FleetPlant.join`, `FleetAgent.join`); after its last day it is inactive
  (`leave`): it orders nothing, meets no demand and is not scored. An excluded series (bad data,
  `CompanyHistory.problems`) never joins: it is held on the safe order (nothing) and reported.
* Blocks. `FleetAgent` runs the agent in blocks of `block` series (series i, at position `index[i]` of the
  company's sorted series, is in block index[i] // block), one agent per block for an agent whose streams
  reset one at a time (the learned model), one per (block, first day) for one whose streams share a schedule (the
  re-tuned rule, whose simulation draws are shared by a batch). A series' orders depend only on its block, so a
  shard of whole blocks (`--ray`) replays exactly as it does in the full run, and the ROS fleet nodes, which
  step the same `FleetAgent` and `FleetPlant`, equal `fleet_replay` bit for bit.
* KPIs per series, per warehouse and in total (`fleet_kpis`), over each series' scored days (its active days
  after the first `econ.warmup`).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.envs.lost_sales import LostSalesBatch, Outcome
from cogol_ros.inventory import history_replay as hr

DEFAULT_BLOCK = 2048
"""Series per agent batch (the unit of a shard)."""
RECORDED = ("profit", "sales", "lost", "onhand", "ordered", "stockout")
"""The per-day outcomes `fleet_replay` keeps (`Outcome` fields)."""
RAY_MAX_RETRIES = 3
"""Times Ray reruns a shard whose worker died (a shard is a pure function of its inputs: the rerun is the run)."""


class FleetPlant:
    """`capacity` series slots of the lost-sales plant and which are active."""

    def __init__(self, capacity: int, econ: hr.Economics, width: int):
        self.econ, self.width = econ, int(width)
        self.batch = LostSalesBatch(capacity, econ.lead_time, econ.penalty, econ.holding_cost,
                                    max_lead_time=max(econ.lead_time, 1))
        self.n = self.batch.n
        self.active = np.zeros(self.n, dtype=bool)
        self.held = np.zeros(self.n, dtype=np.int64)
        """Days an active row's order was not a finite number >= 0 and the row was held on the safe order (0)."""

    def join(self, idx) -> None:
        """Rows `idx` start cold (nothing on hand or in transit) and are active."""
        idx = _rows(idx, self.n)
        self.batch.reset(idx)
        self.active[idx] = True

    def leave(self, idx) -> None:
        """Rows `idx` are inactive: they order nothing and meet no demand."""
        self.active[_rows(idx, self.n)] = False

    def state(self) -> np.ndarray:
        """(N, width + 4): on hand, in transit padded to `width` slots, L, p, h (`history_replay._state`)."""
        return hr._state(self.batch, self.width, self.econ)

    def step(self, orders, demand) -> Outcome:
        """Place `orders` (N,) (rounded to units) and meet `demand` (N,); inactive rows order 0 and meet 0."""
        q = np.asarray(orders, dtype=np.float64).reshape(self.n)
        bad = self.active & ~(np.isfinite(q) & (q >= 0))
        if bad.any():
            self.held += bad
        q = np.where(self.active & ~bad, np.rint(np.nan_to_num(q, nan=0.0, posinf=0.0, neginf=0.0)), 0.0)
        d = np.where(self.active, np.asarray(demand).reshape(self.n), 0)
        return self.batch.step(q.astype(np.int64), d.astype(np.int64))


def _rows(idx, n: int) -> np.ndarray:
    a = np.asarray(idx)
    return np.flatnonzero(a) if a.dtype == bool else a.astype(np.int64).reshape(-1)


def resets_per_stream(agent) -> bool:
    """Whether the agent's streams can start one at a time (`reset(idx)`); the re-tuned rules' cannot (their
    streams share a schedule and refuse it)."""
    probe = agent.with_streams(2)
    try:
        probe.reset(np.array([0]))
    except ValueError:
        return False
    return True


def first_situation(n: int, cycle: int = 1) -> np.ndarray:
    """The situation of a stream's first day (no period played yet): sales 0, sold out, cycle, phase 0."""
    return np.column_stack([np.zeros(n), np.ones(n), np.full(n, float(cycle)), np.zeros(n)])


def next_situation(outcome: Outcome, t: int, cycle: int = 1) -> np.ndarray:
    """The situation after day t: its sales and stock-out flags, the cycle and the next day's phase."""
    n = len(outcome.sales)
    return np.column_stack([outcome.sales, outcome.stockout, np.full(n, float(cycle)),
                            np.full(n, float((t + 1) % cycle))])


class FleetAgent:
    """One lost-sales agent over N series in blocks (see the module doc); `step` as the agent's, orders (N,)."""

    def __init__(self, agent, index, block: int = DEFAULT_BLOCK):
        if isinstance(block, bool) or int(block) != block or block < 1:
            raise ValueError(f"fleet: block must be a positive integer (series), got {block!r}")
        self.agent, self.block = agent, int(block)
        self.index = np.arange(index) if np.ndim(index) == 0 else np.asarray(index, dtype=np.int64)
        self.n = len(self.index)
        self.per_stream = resets_per_stream(agent)
        blocks = self.index // self.block
        self.blocks = [np.flatnonzero(blocks == b) for b in np.unique(blocks)]
        self.active = np.zeros(self.n, dtype=bool)
        self.units: list[list] = []
        """[rows, agent, id] per block (per_stream) or per (block, first day)."""
        self.owner = np.full(self.n, -1, dtype=np.int64)
        """The id of the unit whose orders a stream takes (a stream that joins again belongs to its new batch)."""
        self._ids = 0
        if self.per_stream:
            for rows in self.blocks:
                self._add(rows, agent.with_streams(len(rows)))

    def _add(self, rows: np.ndarray, agent) -> None:
        agent.reset()
        self.units.append([rows, agent, self._ids])
        self.owner[rows] = self._ids
        self._ids += 1

    def join(self, idx) -> None:
        """Streams `idx` start afresh (their first step carries no period)."""
        idx = _rows(idx, self.n)
        if idx.size == 0:
            return
        mark = np.zeros(self.n, dtype=bool)
        mark[idx] = True
        if self.per_stream:
            for rows, a, _ in self.units:
                local = np.flatnonzero(mark[rows])
                if local.size:
                    a.reset(local)
        else:
            for rows in self.blocks:
                new = rows[mark[rows]]
                if new.size:
                    self._add(new, self.agent.with_streams(len(new)))
        self.active[idx] = True

    def leave(self, idx) -> None:
        """Streams `idx` stop (their orders are 0); an agent batch with no active stream left is dropped (a rule's)."""
        self.active[_rows(idx, self.n)] = False
        if not self.per_stream:
            self.units = [u for u in self.units if (self.active[u[0]] & (self.owner[u[0]] == u[2])).any()]

    def step(self, state, situation) -> np.ndarray:
        """Orders (N,) of every active stream (0 elsewhere); blocks without an active stream are not stepped."""
        s, c = np.asarray(state, dtype=np.float64), np.asarray(situation, dtype=np.float64)
        q = np.zeros(self.n)
        for rows, a, uid in self.units:
            mine = self.active[rows] & (self.owner[rows] == uid)
            if not mine.any():
                continue
            out = np.asarray(a.step(s[rows], c[rows]), dtype=np.float64).reshape(len(rows))
            q[rows[mine]] = out[mine]
        return np.where(self.active, q, 0.0)


def load_agent(agent_or_path):
    """A loaded agent, or the agent of a rule or checkpoint file (`agent_files.load_agent_file`)."""
    if isinstance(agent_or_path, (str, os.PathLike)):
        from cogol_ros.inventory.agent_files import load_agent_file

        return load_agent_file(agent_or_path)
    return agent_or_path


def fleet_demand(company) -> tuple[np.ndarray, int, int]:
    """The replay's integer demand (N, D) of every series: its quantities, the sold-out days imputed by
    `history_replay.replay_demand` run over the series' own days (from its first, not over the days before it
    joined), 0 where inactive. Returns (demand, days imputed, values rounded)."""
    q, act = company.quantity, company.active
    days, n = q.shape
    if company.stockout is None:
        demand, imputed, rounded = hr.replay_demand(q, None)
        return np.where(act.T, demand, 0), imputed, rounded
    first = np.maximum(company.first_day, 0)
    last = company.last_day
    rows = first[None, :] + np.arange(days)[:, None]
    valid = rows <= last[None, :]
    rows = np.minimum(rows, days - 1)
    cols = np.broadcast_to(np.arange(n)[None, :], rows.shape)
    aq = np.where(valid, q[rows, cols], 0.0)
    af = np.where(valid, company.stockout[rows, cols], False)
    aligned, imputed, rounded = hr.replay_demand(aq, af)
    out = np.zeros((days, n), dtype=np.int64)
    out[rows[valid], cols[valid]] = aligned.T[valid]
    return out.T, imputed, rounded


def fleet_replay(agent_path_or_agent, company, econ: hr.Economics, series=None, block: int = DEFAULT_BLOCK,
                 cycle: int = 1) -> dict[str, Any]:
    """The offline evaluation of one agent on every series of `company` (or the series `series`): each day the
    series whose first day it is join (plant row and agent stream reset), those past their last leave, the agent
    orders on the plant's state and the last day's situation, the plant meets the day's demand. Returns the per-day
    outcomes as (N, D) arrays (`RECORDED`, and `demand`), `index` (the series' positions in the company), `held`
    (days held on the safe order per series), `imputed` and `rounded`."""
    agent = load_agent(agent_path_or_agent)
    c = company if series is None else company.subset(series)
    slots = hr.agent_lead_slots(agent)
    if econ.lead_time > slots:
        raise ValueError(f"fleet: {getattr(agent, 'name', getattr(agent, 'algo', 'the agent'))} sees a pipeline of "
                         f"{slots} periods (its max_lead_time); --lead-time {econ.lead_time} is longer")
    demand, imputed, rounded = fleet_demand(c)
    n, days = c.num_series, c.days
    plant = FleetPlant(n, econ, slots - 1)
    fleet = FleetAgent(agent, c.index, block)
    out = {k: np.zeros((days, n), dtype=bool if k == "stockout" else np.float64 if k == "profit" else np.int64)
           for k in RECORDED}
    situation = first_situation(n, cycle)
    demand_t = np.ascontiguousarray(demand.T)
    for t in range(days):
        now = c.active[t]
        gone = plant.active & ~now
        if gone.any():
            plant.leave(gone)
            fleet.leave(gone)
        new = now & ~plant.active
        if new.any():
            plant.join(new)
            fleet.join(new)
            situation[new] = first_situation(int(new.sum()), cycle)
        orders = fleet.step(plant.state(), situation)
        o = plant.step(orders, demand_t[t])
        for k in RECORDED:
            out[k][t] = getattr(o, k)
        situation = next_situation(o, t, cycle)
    run = {k: v.T for k, v in out.items()}
    run.update(demand=demand, index=c.index.copy(), held=plant.held.copy(), imputed=imputed, rounded=rounded)
    return run


# -- KPIs -----------------------------------------------------------------------------------------------------------

SUMS = ("profit", "sales", "lost", "demand", "onhand", "stockout", "scored_days", "held")


def scored_days(company, econ: hr.Economics) -> np.ndarray:
    """(D, N) bool: a series' active days after its first `econ.warmup`."""
    since = np.arange(company.days)[:, None] - company.first_day[None, :]
    return company.active & (since >= econ.warmup)


def series_sums(run: dict[str, Any], company, econ: hr.Economics) -> dict[str, np.ndarray]:
    """Per series (N,) the sums over its scored days of profit, sales, lost units, demand, units on hand, days sold
    out, and the number of scored days and days held on the safe order: what every KPI is made of (and what a Ray
    shard returns)."""
    scored = scored_days(company, econ)
    out = {}
    for k in ("profit", "sales", "lost", "demand", "onhand", "stockout"):
        x = np.asarray(run[k]).T
        out[k] = np.where(scored, x, 0).sum(0, dtype=np.float64)
    out["scored_days"] = scored.sum(0).astype(np.int64)
    out["held"] = np.asarray(run.get("held", np.zeros(company.num_series)), dtype=np.int64)
    return out


def _group(s: dict[str, np.ndarray], rows: np.ndarray, n_excluded: int) -> dict[str, Any]:
    scored = rows[s["scored_days"][rows] > 0]
    demand, sales = float(s["demand"][scored].sum()), float(s["sales"][scored].sum())
    days = s["scored_days"][scored]
    return {"series": int(len(rows) + n_excluded), "scored_series": int(len(scored)), "excluded": int(n_excluded),
            "profit": float(s["profit"][scored].sum()),
            "profit_per_day": float((s["profit"][scored] / days).sum()),
            "fill_rate": sales / demand if demand > 0 else 1.0,
            "lost_units": float(s["lost"][scored].sum()),
            "stock_value": float((s["onhand"][scored] / days).sum()),
            "demand": demand, "held_days": int(s["held"][rows].sum())}


def kpis_from_sums(sums: dict[str, np.ndarray], company) -> dict[str, Any]:
    """`fleet_kpis` from `series_sums`."""
    s = sums
    excluded = company.excluded
    keys = company.keys
    per = {}
    for j, key in enumerate(keys):
        if excluded[j]:
            per[key] = {"excluded": company.problems[company.series[j]]}
            continue
        days = int(s["scored_days"][j])
        if days == 0:
            per[key] = {"scored_days": 0, "profit": 0.0, "profit_per_day": None, "fill_rate": None,
                        "lost_units": 0.0, "stock_value": None, "stockout_share": None, "demand": 0.0,
                        "held_days": int(s["held"][j])}
            continue
        d = float(s["demand"][j])
        per[key] = {"scored_days": days, "profit": float(s["profit"][j]),
                    "profit_per_day": float(s["profit"][j] / days),
                    "fill_rate": float(s["sales"][j] / d) if d > 0 else 1.0, "lost_units": float(s["lost"][j]),
                    "stock_value": float(s["onhand"][j] / days), "stockout_share": float(s["stockout"][j] / days),
                    "demand": d, "held_days": int(s["held"][j])}
    wof = company.warehouse_of
    live = np.flatnonzero(~excluded)
    whs = {}
    for i, w in enumerate(company.warehouses):
        rows = live[wof[live] == i]
        whs[w] = _group(s, rows, int((excluded & (wof == i)).sum()))
    return {"total": _group(s, live, int(excluded.sum())), "warehouses": whs, "series": per}


def fleet_kpis(run: dict[str, Any], company, econ: hr.Economics) -> dict[str, Any]:
    """KPIs over the scored days: per series ("warehouse/SKU": profit, profit_per_day, fill_rate, lost_units,
    stock_value = mean units on hand, stockout_share, demand, scored_days, held_days; an excluded series: its
    problem), per warehouse and in total (profit and lost units summed, profit_per_day and stock_value the sums of
    the series' daily means, fill_rate = sales / demand, series counts)."""
    return kpis_from_sums(series_sums(run, company, econ), company)


# -- shards on Ray -----------------------------------------------------------------------------------------------

def shard_blocks(company, block: int, shards: int | None = None) -> list[np.ndarray]:
    """Series positions split into at most `shards` (default: one per block) contiguous runs of whole blocks."""
    blocks = company.index // block
    ids = np.unique(blocks)
    groups = np.array_split(ids, min(len(ids), shards or len(ids)))
    return [np.flatnonzero(np.isin(blocks, g)) for g in groups if len(g)]


def shard_sums(agent_file: tuple[str, bytes], company, econ: hr.Economics, block: int = DEFAULT_BLOCK,
               cycle: int = 1) -> dict[str, np.ndarray]:
    """One shard: the agent (its file's name and bytes, so a node needs no copy of it) over the shard's series;
    their `series_sums`."""
    import tempfile

    try:  # a task has one CPU (num_cpus=1): one torch thread (the learned model's), as the reproduce jobs run
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    name, data = agent_file
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / Path(name).name
        path.write_bytes(data)
        agent = load_agent(path)
    run = fleet_replay(agent, company, econ, block=block, cycle=cycle)
    return series_sums(run, company, econ)


def ray_series_sums(address: str, agent_path: str | Path, company, econ: hr.Economics, block: int = DEFAULT_BLOCK,
                    cycle: int = 1, shards: int | None = None, task=None) -> dict[str, np.ndarray]:
    """`series_sums` of the agent over the company, its shards as Ray tasks (one CPU each, a dead worker's task
    rerun up to RAY_MAX_RETRIES times) on the cluster at `address` ("auto": the one this machine belongs to); equal
    to the local run's. `task` replaces `shard_sums` (a test's)."""
    try:
        import ray
    except ImportError:
        raise ValueError("--ray needs Ray: pip install -c constraints.txt '.[ray]' (docs/ray.md)") from None

    import cogol_ros

    root = str(Path(cogol_ros.__file__).resolve().parents[1])
    if not ray.is_initialized():
        ray.init(address=address, runtime_env={"env_vars": {"PYTHONPATH": root}}, log_to_driver=False)
    remote = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(task or shard_sums)
    agent_file = (Path(agent_path).name, Path(agent_path).read_bytes())
    parts = shard_blocks(company, block, shards)
    results = ray.get([remote.remote(agent_file, company.subset(p), econ, block, cycle) for p in parts])
    order = np.concatenate(parts)
    out = {}
    for k in SUMS:
        merged = np.concatenate([r[k] for r in results])
        full = np.empty_like(merged)
        full[order] = merged
        out[k] = full
    return out
