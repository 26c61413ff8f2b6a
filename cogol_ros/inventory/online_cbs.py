"""An online rule on the agent's information: capped base-stock re-tuned from a Kaplan-Meier estimate of sales.

What it knows is what an agent knows: L, p and h, its own orders and stock, and each period's sales with a
stock-out flag (never demand). It starts cold with the prior of the online-learning protocol (Lyu, Zhang &
Xin 2024; TED Table 2: a deterministic demand of `initial_demand` = 12, for which CBS orders 12 a period up
to (L + 1) x 12). At the periods of `retune_at` (epochs that double, like the online methods' epochs) each
trajectory re-estimates demand with the product-limit estimator (`cogol_ros.inventory.kaplan_meier`) and
re-tunes its (S, r) for that estimate by simulation: a stencil of candidates around the current ones, all on
the same simulated demand (common random numbers), moving to the best, a few rounds. This is the
certainty-equivalent version of the published UCB-KM methods (no confidence bonus), on equal information.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.inventory.kaplan_meier import KaplanMeier
from cogol_ros.inventory.lost_sales_rules import run_lanes

STENCIL_LEVEL = (-4, -2, -1, 0, 1, 2, 4)
STENCIL_CAP = (-2, -1, 0, 1, 2)


@dataclass(frozen=True)
class OnlineCBSConfig:
    """How the online rule learns (fixed before any evaluation on the 16 instances)."""

    initial_demand: float = 12.0
    """The prior before data: a deterministic demand of this many units (the online protocol's 12)."""
    retune_at: tuple[int, ...] = (10, 20, 40, 80, 160, 320, 640, 1280)
    """Periods (0-based, before ordering) at which (S, r) are re-tuned from the estimate so far."""
    min_events: int = 5
    """Re-tune a trajectory only once it has this many uncensored sales observations."""
    paths: int = 8
    """Simulated demand paths per trajectory and candidate when tuning."""
    sim_periods: int = 260
    sim_warmup: int = 60
    first_rounds: int = 6
    """Stencil rounds at a trajectory's first re-tuning (from a newsvendor start), then `rounds`."""
    rounds: int = 3
    support: int = 512
    seed: int = 0

    def __post_init__(self):
        if not self.initial_demand > 0:
            raise ValueError(f"OnlineCBSConfig.initial_demand must be > 0, got {self.initial_demand}")
        if list(self.retune_at) != sorted(set(self.retune_at)) or any(t < 1 for t in self.retune_at):
            raise ValueError(f"OnlineCBSConfig.retune_at must be increasing periods >= 1, got {self.retune_at}")
        for name in ("min_events", "paths", "first_rounds", "rounds"):
            if getattr(self, name) < 1:
                raise ValueError(f"OnlineCBSConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.sim_warmup < self.sim_periods:
            raise ValueError("OnlineCBSConfig: sim_warmup must be in 0..sim_periods - 1")


def tune_cbs_under(pmf: np.ndarray, lead_time: int, holding: float, penalty: float, level: np.ndarray,
                   cap: np.ndarray, rounds: int, cfg: OnlineCBSConfig, rng: np.random.Generator):
    """For each row's demand distribution `pmf` (N, K), move (level, cap) (N,) to the best of a stencil around
    them by simulation, `rounds` times or until none moves. Returns the new (level, cap)."""
    n, k = pmf.shape
    cdf = np.cumsum(pmf, axis=1)
    cdf[:, -1] = 1.0
    u = rng.random(cfg.paths * cfg.sim_periods)
    demand = np.stack([np.minimum(np.searchsorted(cdf[i], u), k - 1) for i in range(n)])
    demand_t = np.ascontiguousarray(demand.reshape(n * cfg.paths, cfg.sim_periods).T)
    ds, dr = (a.ravel() for a in np.meshgrid(STENCIL_LEVEL, STENCIL_CAP, indexing="ij"))
    level, cap = level.astype(np.int64).copy(), cap.astype(np.int64).copy()
    for _ in range(rounds):
        levels = np.maximum(level[None, :] + ds[:, None], 0)
        caps = np.maximum(cap[None, :] + dr[:, None], 0)
        run = run_lanes(demand_t, lead_time, holding, penalty, np.repeat(levels, cfg.paths, axis=1),
                        np.repeat(caps, cfg.paths, axis=1), cfg.sim_warmup)
        cost = run.cost.reshape(len(ds), n, cfg.paths).mean(-1)
        best = np.argmin(cost, axis=0)
        stay = cost[np.flatnonzero((ds == 0) & (dr == 0))[0]] <= cost[best, np.arange(n)]
        best = np.where(stay, np.flatnonzero((ds == 0) & (dr == 0))[0], best)
        moved = ~stay
        level, cap = levels[best, np.arange(n)], caps[best, np.arange(n)]
        if not moved.any():
            break
    return level, cap


def retune_rows(km: KaplanMeier, rows: np.ndarray, level: np.ndarray, cap: np.ndarray, tuned: np.ndarray,
                lead_time: int, holding: float, penalty: float, cfg: OnlineCBSConfig, rng: np.random.Generator) -> None:
    """Re-tune (level, cap) in place on the trajectories `rows` (of one L, h, p) whose estimate has `min_events`
    uncensored sales: those tuned before from where they are (`rounds`), the others from a newsvendor start for
    the estimate, (L + 1) means plus half a spread and a cap of one mean (`first_rounds`)."""
    ready = km.num_events[rows] >= cfg.min_events
    for first, group in ((True, rows[ready & ~tuned[rows]]), (False, rows[ready & tuned[rows]])):
        if group.size == 0:
            continue
        pmf = km.pmf()[group]
        if first:
            mu = pmf @ np.arange(km.support)
            sd = np.sqrt(np.maximum(pmf @ np.arange(km.support) ** 2 - mu ** 2, 0.0))
            level[group] = np.rint((lead_time + 1) * mu + 0.5 * sd * np.sqrt(lead_time + 1))
            cap[group] = np.rint(mu) + 1
        level[group], cap[group] = tune_cbs_under(pmf, lead_time, holding, penalty, level[group], cap[group],
                                                  cfg.first_rounds if first else cfg.rounds, cfg, rng)
        tuned[group] = True


@dataclass
class OnlineRun:
    """Profit per period of the online rule from a cold start, per trajectory."""

    profit_prefix: dict[int, np.ndarray]
    """T -> (N,) mean profit over the first T periods."""
    levels: np.ndarray = field(repr=False)
    """(N,) the final S."""
    caps: np.ndarray = field(repr=False)
    orders: np.ndarray = field(repr=False)
    """(N, T) every order placed."""


def run_online_cbs(demand, lead_time: int, holding: float, penalty: float, horizons,
                   cfg: OnlineCBSConfig | None = None, history: tuple[np.ndarray, np.ndarray] | None = None) -> OnlineRun:
    """The online rule on every trajectory (row) of `demand` (N, T) from a cold start; the dynamics are
    `LostSalesBatch`'s, and the rule sees only sales and stock-out flags. `history` (sales, stock-out flags), each
    (N, H), is an offline record of earlier periods: its estimate starts from them and it tunes before the first
    order (then on its schedule)."""
    cfg = cfg or OnlineCBSConfig()
    d = np.asarray(demand)
    n, length = d.shape
    horizons = sorted(int(h) for h in horizons)
    if not horizons or horizons[-1] > length:
        raise ValueError(f"online CBS: horizons {horizons} must be within the {length} periods of demand")
    rng = np.random.default_rng(cfg.seed)
    batch = LostSalesBatch(n, lead_time, penalty, holding)
    km = KaplanMeier(n, cfg.support)
    level = np.full(n, int(round((lead_time + 1) * cfg.initial_demand)), dtype=np.int64)
    cap = np.full(n, int(round(cfg.initial_demand)), dtype=np.int64)
    tuned = np.zeros(n, dtype=bool)
    profit = np.zeros(n)
    prefix = {}
    placed = np.zeros((n, horizons[-1]), dtype=np.int64)
    retune = set(cfg.retune_at)
    if history is not None:
        sales, flags = (np.asarray(v) for v in history)
        if sales.shape != flags.shape or sales.ndim != 2 or len(sales) != n:
            raise ValueError(f"online CBS: history must be (sales, stock-out) arrays of ({n}, H), got {sales.shape}, "
                             f"{flags.shape}")
        for j in range(sales.shape[1]):
            km.add(sales[:, j], flags[:, j] > 0.5)
        retune.add(0)
    for t in range(horizons[-1]):
        if t in retune:
            retune_rows(km, np.arange(n), level, cap, tuned, lead_time, holding, penalty, cfg, rng)
        placed[:, t] = capped_base_stock(level, batch.position, cap)
        out = batch.step(placed[:, t], d[:, t])
        km.add(out.sales, out.stockout)
        profit += out.profit
        if t + 1 in horizons:
            prefix[t + 1] = profit / (t + 1)
    return OnlineRun(prefix, level, cap, placed)
