"""The lost-sales literature's rules, simulated for many parameter candidates at once, and tuned per instance.

| rule                | order in period t                                     | parameters          |
|---------------------|-------------------------------------------------------|---------------------|
| base-stock (BS)     | max(S - position, 0)                                  | S                   |
| capped base-stock   | min(max(S - position, 0), r) (Xin 2021)               | S, cap r            |
| constant order      | r                                                     | r                   |
| myopic              | argmin_q E[cost of period t + L] (Zipkin 2008's        | none (the true      |
|                     | "Myopic": the period the order arrives in)            | distribution)       |

All four are one family for the simulator: BS is CBS with no cap and constant order is CBS with no level, so
`simulate_cbs` scores a whole grid of (S, r) in one vectorised pass over (candidates x trajectories), on one
demand matrix (common random numbers: every candidate meets the same demand). The dynamics are those of
`cogol_ros.envs.lost_sales.LostSalesBatch` (a test checks that both give the same costs), written here with a
ring buffer for one lead time, which is what makes a 1000-trajectory x 5000-period grid affordable.

Tuned with the true demand distribution, these are references with more information than an agent that must
infer demand (`tune_cbs` etc.); their parameters are chosen on tuning samples and scored on another.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogol_ros.envs.demand_families import DemandModel

NO_LIMIT = 1 << 40
"""A level or cap that never binds."""


@dataclass(frozen=True)
class RuleRun:
    """Per candidate and trajectory, what a rule did."""

    cost: np.ndarray
    """(C, N) mean cost per period over the scored periods (after the warm-up)."""
    profit_prefix: dict[int, np.ndarray]
    """T -> (C, N) mean profit per period over the first T periods from the cold start (no warm-up)."""

    @property
    def mean_cost(self) -> np.ndarray:
        return self.cost.mean(-1)


def _check(demand, lead_time: int, holding: float, penalty: float, warmup: int) -> np.ndarray:
    d = np.asarray(demand)
    if d.ndim != 2 or d.size == 0 or not np.issubdtype(d.dtype, np.integer) or np.any(d < 0):
        raise ValueError(f"lost-sales rules: demand must be a non-empty (N, T) integer matrix >= 0, "
                         f"got {d.dtype} {d.shape}")
    if int(lead_time) != lead_time or lead_time < 0:
        raise ValueError(f"lost-sales rules: lead_time must be an integer >= 0, got {lead_time}")
    if not (holding > 0 and penalty > 0):
        raise ValueError(f"lost-sales rules: h and p must be > 0, got h={holding}, p={penalty}")
    if not 0 <= warmup < d.shape[1]:
        raise ValueError(f"lost-sales rules: warmup {warmup} must leave periods to score ({d.shape[1]})")
    return d


def simulate_cbs(demand, lead_time: int, holding: float, penalty: float, levels, caps, warmup: int = 0,
                 horizons=()) -> RuleRun:
    """Capped base-stock with level `levels[c]` and cap `caps[c]` (NO_LIMIT: none) for every candidate c, on
    every trajectory (row) of `demand` (N, T), each from a cold start. Costs count the periods after `warmup`;
    `horizons` T also give the mean profit over periods 0..T-1."""
    d = _check(demand, lead_time, holding, penalty, warmup)
    levels = np.asarray(levels, dtype=np.int64).reshape(-1, 1)
    caps = np.asarray(caps, dtype=np.int64).reshape(-1, 1)
    if levels.shape != caps.shape or np.any(levels < 0) or np.any(caps < 0):
        raise ValueError("lost-sales rules: levels and caps must be equally many integers >= 0")
    return run_lanes(np.ascontiguousarray(d.T), lead_time, holding, penalty, levels, caps, warmup, horizons)


def run_lanes(demand_t: np.ndarray, lead_time: int, holding: float, penalty: float, levels: np.ndarray,
              caps: np.ndarray, warmup: int = 0, horizons=()) -> RuleRun:
    """The simulation core: demand (T, X) of X lanes, levels and caps broadcastable to (C, X); cold starts.
    Returns per (candidate, lane) means."""
    length, lanes = demand_t.shape
    horizons = sorted(int(h) for h in horizons)
    if horizons and not 1 <= horizons[0] <= horizons[-1] <= length:
        raise ValueError(f"lost-sales rules: horizons must lie in 1..{length}, got {horizons}")
    shape = np.broadcast_shapes(levels.shape, caps.shape, (1, lanes))
    onhand = np.zeros(shape, dtype=np.int64)
    position = np.zeros(shape, dtype=np.int64)
    ring = np.zeros((max(lead_time, 1),) + shape, dtype=np.int64)
    order = np.empty(shape, dtype=np.int64)
    sales = np.empty(shape, dtype=np.int64)
    held = np.zeros(shape, dtype=np.int64)
    sold_after = np.zeros(shape, dtype=np.int64)
    sold = np.zeros(shape, dtype=np.int64)
    held_all = np.zeros(shape, dtype=np.int64)
    prefix = {}
    for t in range(length):
        if lead_time:
            slot = ring[t % lead_time]
            onhand += slot
        np.subtract(levels, position, out=order)
        np.maximum(order, 0, out=order)
        np.minimum(order, caps, out=order)
        if lead_time:
            slot[...] = order
        else:
            onhand += order
        position += order
        np.minimum(onhand, demand_t[t], out=sales)
        onhand -= sales
        position -= sales
        sold += sales
        held_all += onhand
        if t >= warmup:
            held += onhand
            sold_after += sales
        if horizons and t + 1 in horizons:
            prefix[t + 1] = (penalty * sold - holding * held_all) / (t + 1)
    lost_after = demand_t[warmup:].sum(0)[None, :] - sold_after
    cost = (holding * held + penalty * lost_after) / (length - warmup)
    return RuleRun(cost=cost, profit_prefix=prefix)


def _transitions(pmf: np.ndarray) -> np.ndarray:
    """T[i, j] = P((i - D)^+ = j): a row of an on-hand distribution times T is its distribution after a
    period's sales."""
    k = len(pmf)
    tail = np.concatenate([[1.0], 1.0 - np.cumsum(pmf)[:-1]])  # P(D >= i)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    m = np.where((j >= 1) & (j <= i), pmf[np.clip(i - j, 0, k - 1)], 0.0)
    m[:, 0] = tail
    return m


def simulate_myopic(demand, model: DemandModel, lead_time: int, holding: float, penalty: float, warmup: int = 0,
                    horizons=()) -> RuleRun:
    """Zipkin's myopic rule with the true demand distribution: order the smallest q with
    P(W + q >= D_{t+L}) >= p / (p + h), W the on-hand at the start of period t + L before this order arrives
    (propagated exactly from the state through L periods of lost-sales dynamics), D_{t+L} that period's demand.
    One candidate (C = 1) on every row of `demand`. W never exceeds the inventory position, so the
    distributions only span 0..max position."""
    d = _check(demand, lead_time, holding, penalty, warmup)
    n, length = d.shape
    fractile = penalty / (penalty + holding)
    q_top = max(model.quantile(fractile, c) for c in range(model.cycle))  # the order when W = 0
    big = int(d.max()) + q_top + 2
    pmfs = [model.pmf(big, c) for c in range(model.cycle)]
    cdfs = [np.cumsum(f) for f in pmfs]
    trans = [_transitions(f) for f in pmfs]
    onhand = np.zeros(n, dtype=np.int64)
    pipe = np.zeros((n, max(lead_time, 1)), dtype=np.int64)
    held, lost_after, sold, held_all = (np.zeros(n) for _ in range(4))
    prefix = {}
    rows = np.arange(n)
    qs = np.arange(q_top + 1)
    for t in range(length):
        k = int((onhand + pipe.sum(-1)).max()) + 1
        if k > big - q_top - 1:  # positions beyond the tables: grow them
            big = 2 * k + q_top
            pmfs = [model.pmf(big, c) for c in range(model.cycle)]
            cdfs = [np.cumsum(f) for f in pmfs]
            trans = [_transitions(f) for f in pmfs]
        cols = np.arange(k)
        dist = np.zeros((n, k))
        dist[rows, onhand] = 1.0
        for j in range(lead_time):
            dist = dist @ trans[(t + j) % model.cycle][:k, :k]
            if j < lead_time - 1:  # the order due at the start of t + j + 1 arrives
                src = cols[None, :] - pipe[:, j][:, None]
                dist = np.where(src >= 0, np.take_along_axis(dist, np.clip(src, 0, k - 1), axis=1), 0.0)
        # P(W + q >= D) = sum_w P(W = w) F_D(w + q), every q at once; the smallest q reaching the fractile
        reach = dist @ cdfs[(t + lead_time) % model.cycle][np.add.outer(cols, qs)]
        ok = reach >= fractile - 1e-12
        q = np.where(ok.any(-1), ok.argmax(-1), q_top).astype(np.int64)
        if lead_time == 0:
            onhand += q
        else:
            pipe[:, lead_time - 1] += q
        sales = np.minimum(onhand, d[:, t])
        onhand -= sales
        sold += sales
        held_all += onhand
        if t >= warmup:
            held += onhand
            lost_after += d[:, t] - sales
        if horizons and t + 1 in horizons:
            prefix[t + 1] = ((penalty * sold - holding * held_all) / (t + 1))[None, :]
        if lead_time:
            onhand += pipe[:, 0]
            pipe[:, :-1] = pipe[:, 1:]
            pipe[:, -1] = 0
    cost = (holding * held + penalty * lost_after) / (length - warmup)
    return RuleRun(cost=cost[None, :], profit_prefix=prefix)


@dataclass(frozen=True)
class Tuned:
    """A rule's parameters chosen with the true distribution, and how they were chosen."""

    rule: str
    level: int
    cap: int
    tuning_cost: float
    """Mean cost of the chosen parameters on the selection sample."""
    candidates: int


def _pick(demand_tune, demand_select, lead_time, holding, penalty, levels, caps, warmup, keep: int):
    """Score every (level, cap) on the tuning sample, re-score the `keep` best on the selection sample and
    return the best there: (level, cap, its selection cost)."""
    first = simulate_cbs(demand_tune, lead_time, holding, penalty, levels, caps, warmup).mean_cost
    best = np.argsort(first, kind="stable")[:keep]
    second = simulate_cbs(demand_select, lead_time, holding, penalty, levels[best], caps[best], warmup).mean_cost
    j = int(np.argmin(second))
    return int(levels[best][j]), int(caps[best][j]), float(second[j])


def lead_time_fractile(model: DemandModel, lead_time: int, q: float, draws: int = 200_000, seed: int = 7) -> int:
    """The q-quantile of demand over L + 1 consecutive periods (sampled; it sizes the search grids only)."""
    rng = np.random.default_rng(seed)
    total = model.sample((draws, lead_time + 1), rng).sum(-1)
    return int(np.quantile(total, q))


def tune_rules(model: DemandModel, lead_time: int, holding: float, penalty: float, demand_tune, demand_select,
               warmup: int, keep: int = 6) -> dict[str, Tuned]:
    """BS, CBS and constant order tuned with the true distribution: every integer candidate of a grid that
    contains the newsvendor bounds of TED/Xin (S up to the p/(p+h) fractile of L + 1 periods' demand, the cap
    up to that fractile of one period's), scored on `demand_tune`, the `keep` best re-scored on
    `demand_select`."""
    frac = penalty / (penalty + holding)
    s_hi = lead_time_fractile(model, lead_time, frac) + 5
    r_hi = max(model.quantile(frac, c) for c in range(model.cycle)) + 2
    mean = float(np.mean(model.means))
    out = {}
    s_grid = np.arange(0, s_hi + 1)
    s, _, c = _pick(demand_tune, demand_select, lead_time, holding, penalty, s_grid,
                    np.full(len(s_grid), NO_LIMIT), warmup, keep)
    out["base_stock"] = Tuned("base_stock", s, NO_LIMIT, c, len(s_grid))
    r_grid = np.arange(0, int(np.ceil(mean)) + 1)
    _, r, c = _pick(demand_tune, demand_select, lead_time, holding, penalty, np.full(len(r_grid), NO_LIMIT),
                    r_grid, warmup, keep)
    out["constant_order"] = Tuned("constant_order", NO_LIMIT, r, c, len(r_grid))
    ls, lr = np.meshgrid(np.arange(max(out["base_stock"].level - 2, 0), s_hi + 1),
                         np.arange(max(r - 1, 0), r_hi + 1), indexing="ij")
    s, r, c = _pick(demand_tune, demand_select, lead_time, holding, penalty, ls.ravel(), lr.ravel(), warmup, keep)
    out["capped_base_stock"] = Tuned("capped_base_stock", s, r, c, ls.size)
    return out


def tune_cbs_at_scale(demand_tune, lead_time: int, holding: float, penalty: float, warmup: int,
                      capped: bool = True, rounds: int = 60) -> tuple[int, int, float]:
    """Capped base-stock (or, `capped=False`, base-stock) tuned on `demand_tune` (N, T) at any demand scale: a
    pattern search from the newsvendor start (S the p / (p + h) fractile of L + 1 periods' demand, no cap) whose
    steps start at a quarter of the mean lead-time demand and halve down to one unit, every candidate scored on
    the same demand (common random numbers). The integer grid of `tune_rules` is the same search where demand
    is small; at a mean of thousands it would be millions of candidates. Returns (S, r, cost per period)."""
    d = _check(demand_tune, lead_time, holding, penalty, warmup)
    frac = penalty / (penalty + holding)
    lead_sums = np.lib.stride_tricks.sliding_window_view(d, lead_time + 1, axis=1).sum(-1)
    level = int(np.quantile(lead_sums, frac))
    mean = float(d.mean())
    cap = int(NO_LIMIT)
    if capped:
        cap = max(int(np.ceil(np.quantile(d, frac))), 1)
    step_s = max(int(round(0.25 * mean * (lead_time + 1))), 1)
    step_r = max(int(round(0.25 * mean)), 1)

    def cost_of(levels, caps):
        return simulate_cbs(d, lead_time, holding, penalty, levels, caps, warmup).mean_cost

    best = float(cost_of([level], [cap])[0])
    for _ in range(rounds):
        ds = np.array([-2, -1, 0, 1, 2]) * step_s
        dr = np.array([-2, -1, 0, 1, 2]) * step_r if capped else np.array([0])
        s_grid, r_grid = (a.ravel() for a in np.meshgrid(level + ds, (cap + dr) if capped else [cap], indexing="ij"))
        keep = (s_grid >= 0) & (r_grid >= 0)
        costs = cost_of(s_grid[keep], r_grid[keep])
        j = int(np.argmin(costs))
        if costs[j] < best - 1e-12:
            best, level, cap = float(costs[j]), int(s_grid[keep][j]), int(r_grid[keep][j])
        elif step_s == 1 and step_r == 1:
            break
        else:
            step_s, step_r = max(step_s // 2, 1), max(step_r // 2, 1)
    return level, cap, best


def tune_lanes(demand_t: np.ndarray, paths: int, lead_time: int, holding: float, penalty: float, warmup: int,
               level: np.ndarray, cap: np.ndarray, step_s: np.ndarray, step_r: np.ndarray, rounds: int,
               capped: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The pattern search of `tune_cbs_at_scale` for N streams at once: `demand_t` (T, N x paths) holds each
    stream's simulated paths side by side, (level, cap, step_s, step_r) are (N,) starts and first steps. Each
    round scores a 5 x 5 stencil (5 x 1 without a cap) around every stream's (S, r) on its own paths, moves the
    streams that improve and halves the steps of the others, until every step is one unit and nothing moves.
    Returns the tuned (S, r) (N,)."""
    lanes = demand_t.shape[1]
    n = len(level)
    if lanes != n * paths:
        raise ValueError(f"lost-sales rules: {lanes} demand lanes for {n} streams x {paths} paths")
    level, cap = np.asarray(level, np.int64).copy(), np.asarray(cap, np.int64).copy()
    step_s, step_r = np.maximum(np.asarray(step_s, np.int64), 1), np.maximum(np.asarray(step_r, np.int64), 1)
    if not capped:
        cap = np.full(n, NO_LIMIT, dtype=np.int64)
    ds, dr = (a.ravel() for a in np.meshgrid([-2, -1, 0, 1, 2], [-2, -1, 0, 1, 2] if capped else [0], indexing="ij"))
    centre = int(np.flatnonzero((ds == 0) & (dr == 0))[0])
    active = np.ones(n, dtype=bool)
    for _ in range(rounds):
        # only the streams still searching are simulated (lanes are independent: the same costs, less work)
        on = np.flatnonzero(active)
        lanes_on = demand_t if len(on) == n else demand_t[:, (on[:, None] * paths + np.arange(paths)).ravel()]
        levels = np.maximum(level[None, on] + ds[:, None] * step_s[None, on], 0)
        caps = (np.maximum(cap[None, on] + dr[:, None] * step_r[None, on], 0) if capped
                else np.broadcast_to(cap[on], levels.shape))
        run = run_lanes(lanes_on, lead_time, holding, penalty, np.repeat(levels, paths, axis=1),
                        np.repeat(caps, paths, axis=1), warmup)
        cost = run.cost.reshape(len(ds), len(on), paths).mean(-1)
        best = np.argmin(cost, axis=0)
        rows = np.arange(len(on))
        moved = np.zeros(n, dtype=bool)
        moved[on] = cost[best, rows] < cost[centre, rows] - 1e-12
        level[on] = np.where(moved[on], levels[best, rows], level[on])
        cap[on] = np.where(moved[on], caps[best, rows], cap[on])
        shrink = active & ~moved
        finished = shrink & (step_s == 1) & (step_r == 1)
        step_s = np.where(shrink, np.maximum(step_s // 2, 1), step_s)
        step_r = np.where(shrink, np.maximum(step_r // 2, 1), step_r)
        active &= ~finished
        if not active.any():
            break
    return level, cap
