"""Capped base-stock re-tuned by simulation from a scale-free, forgetting estimate of censored demand.

The online KM-CBS rule (`online_cbs`) is the field's equal-information reference, but it counts demand on an
integer grid of 512 values, searches (S, r) in steps of a unit from a prior of 12 and never forgets: it breaks
above a mean of ~25 a period and after a level shift. This rule keeps its idea (certainty equivalence: tune CBS
on simulated demand from the current estimate, common random numbers across candidates) and changes what it
estimates and how it searches:

- the estimate is `demand_estimate.CensoredDemand`: relative to the stream's own level (any scale), with
  forgetting and a change detector, and growing while every period sells out;
- demand is simulated from a negative binomial (or, under-dispersed, a Poisson) with the estimate's mean and
  variance, so a slow mover's zeros and a fast mover's near-normal totals are both right;
- the search is `lost_sales_rules.tune_lanes`: a pattern search whose steps start at a fraction of the mean
  lead-time demand and halve to one unit, for all streams at once;
- it re-tunes on a doubling schedule, then every `every` periods, and at once after the detector's alarm.

The seasonal profile scales the tuned level by the coming L + 1 periods' forecast over L + 1 levels, and the cap
by this period's profile.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cogol_ros.config_json import to_json
from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.inventory.demand_estimate import CensoredDemand, EstimateConfig
from cogol_ros.inventory.lost_sales_rules import tune_lanes


@dataclass(frozen=True)
class EstimatedCBSConfig:
    """How the rule learns (fixed before any scale sweep; unitless)."""

    estimate: dict[str, Any] = field(default_factory=dict)
    """`EstimateConfig` fields over its defaults."""
    retune_at: tuple[int, ...] = (2, 5, 10, 20, 40, 80, 160)
    """Periods of the first re-tunings (0-based, before ordering); then every `every` periods."""
    every: int = 100
    paths: int = 12
    """Simulated demand paths per stream when tuning."""
    sim_periods: int = 240
    sim_warmup: int = 40
    rounds: int = 24
    capped: bool = True
    seed: int = 0

    def __post_init__(self):
        object.__setattr__(self, "retune_at", tuple(int(t) for t in self.retune_at))
        EstimateConfig(**self.estimate)
        if list(self.retune_at) != sorted(set(self.retune_at)) or any(t < 0 for t in self.retune_at):
            raise ValueError(f"EstimatedCBSConfig.retune_at must be increasing periods >= 0, got {self.retune_at}")
        for name in ("every", "paths", "rounds"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"EstimatedCBSConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.sim_warmup < self.sim_periods:
            raise ValueError("EstimatedCBSConfig: sim_warmup must be in 0..sim_periods - 1")

    def to_dict(self) -> dict[str, Any]:
        return to_json(self)


def sample_counts(mean: np.ndarray, var: np.ndarray, shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """Integer demand (N, P, T) with per-stream mean and variance: negative binomial where var > mean, else
    Poisson."""
    m = np.maximum(np.asarray(mean, dtype=np.float64), 1e-9)[:, None, None]
    v = np.asarray(var, dtype=np.float64)[:, None, None]
    over = v > m * (1 + 1e-6)
    size = np.where(over, m ** 2 / np.maximum(v - m, 1e-12), 1.0)
    prob = np.where(over, size / (size + m), 0.5)
    lam = rng.gamma(np.broadcast_to(size, (len(m),) + shape), 1.0) * (m / size)
    lam = np.where(over, lam, np.broadcast_to(m, lam.shape))
    return rng.poisson(lam).astype(np.int64)


class EstimatedCBS:
    """N streams of one (L, p, h): `order(position, phase)` before the period's demand, `observe(sales, stockout,
    phase)` after it."""

    def __init__(self, n: int, lead_time: int, penalty: float, holding: float, cfg: EstimatedCBSConfig | None = None):
        self.cfg = cfg or EstimatedCBSConfig()
        self.n, self.lead_time, self.penalty, self.holding = int(n), int(lead_time), float(penalty), float(holding)
        if self.lead_time < 0 or not (self.penalty > 0 and self.holding > 0):
            raise ValueError(f"estimated CBS: needs L >= 0 and p, h > 0; got {lead_time}, {penalty}, {holding}")
        self.estimate = CensoredDemand(self.n, EstimateConfig(**self.cfg.estimate))
        # the geometric search for the scale per period of a sold-out run, slowed by the lead time the orders take
        self.estimate.growth = self.estimate.growth / (self.lead_time + 1)
        self.reset()

    def reset(self) -> None:
        self.estimate.reset()
        self.rng = np.random.default_rng(self.cfg.seed)
        self.level = np.zeros(self.n)
        self.cap = np.zeros(self.n)
        self.base = np.zeros(self.n)
        """The (deseasonalised) level the parameters were tuned for."""
        self.tuned = np.zeros(self.n, dtype=bool)
        self.t = 0
        self._alarms = np.zeros(self.n, dtype=np.int64)
        self._retune(np.arange(self.n))

    def _retune(self, rows: np.ndarray) -> None:
        c, est = self.cfg, self.estimate
        mean, var = est.level[rows], est.var[rows]
        demand = sample_counts(mean, var, (c.paths, c.sim_periods), self.rng)
        demand_t = np.ascontiguousarray(demand.reshape(len(rows) * c.paths, c.sim_periods).T)
        lead = self.lead_time
        crit = self.penalty / (self.penalty + self.holding)
        sd = np.sqrt(var * (lead + 1))
        start_s = np.where(self.tuned[rows], self.level[rows] * mean / np.maximum(self.base[rows], 1e-9),
                           (lead + 1) * mean + sd * np.sqrt(2.0) * _erfinv(2 * crit - 1))
        start_r = np.where(self.tuned[rows], self.cap[rows] * mean / np.maximum(self.base[rows], 1e-9),
                           mean + np.sqrt(var))
        level, cap = np.maximum(np.rint(start_s), 0), np.maximum(np.rint(start_r), 1)
        step_s = np.maximum(np.rint(np.where(self.tuned[rows], 0.05, 0.25) * (lead + 1) * mean), 1)
        step_r = np.maximum(np.rint(np.where(self.tuned[rows], 0.05, 0.25) * mean), 1)
        level, cap = tune_lanes(demand_t, c.paths, lead, self.holding, self.penalty, c.sim_warmup, level, cap,
                                step_s, step_r, c.rounds, capped=c.capped)
        self.level[rows], self.cap[rows], self.base[rows] = level, cap, mean
        self.tuned[rows] = True

    def order(self, position, phase=0) -> np.ndarray:
        """The orders (N,) this period, on the inventory position (on hand plus in transit)."""
        if self.t in self.cfg.retune_at or (self.t > max(self.cfg.retune_at, default=0) and self.t % self.cfg.every == 0):
            self._retune(np.arange(self.n))
        else:
            alarmed = np.flatnonzero(self.estimate.alarms != self._alarms)
            if alarmed.size:
                self._retune(alarmed)
        self._alarms = self.estimate.alarms.copy()
        est = self.estimate
        mean, _ = est.lead_demand(phase, self.lead_time)
        lvl = np.maximum(est.level, 1e-9)
        season = mean / (lvl * (self.lead_time + 1))
        now = est.mean_ahead(phase, 1)[:, 0] / lvl
        drift = est.level / np.maximum(self.base, 1e-9)  # the level moved since the tuning: scale with it
        level = self.level * drift * season
        cap = self.cap * drift * now if self.cfg.capped else np.inf
        q = capped_base_stock(level, np.asarray(position, dtype=np.float64), cap)
        return np.rint(q).astype(np.int64)

    def observe(self, sales, stockout, phase=0) -> None:
        self.estimate.observe(sales, stockout, phase)
        self.t += 1


def _erfinv(x):
    from scipy import special

    return special.erfinv(np.clip(x, -0.999999, 0.999999))


def run_estimated_cbs(demand, lead_time: int, holding: float, penalty: float, horizons,
                      cfg: EstimatedCBSConfig | None = None, history: tuple[np.ndarray, np.ndarray] | None = None,
                      phase0: int = 0) -> dict[int, np.ndarray]:
    """The rule on every trajectory (row) of `demand` (N, T) from a cold start (`history`: sales and stock-out
    flags (N, H) seen before, as `online_cbs.run_online_cbs` takes them). Returns T -> (N,) mean profit over the
    first T periods."""
    d = np.asarray(demand)
    n, length = d.shape
    horizons = sorted(int(h) for h in horizons)
    if not horizons or horizons[-1] > length:
        raise ValueError(f"estimated CBS: horizons {horizons} must be within the {length} periods of demand")
    rule = EstimatedCBS(n, lead_time, penalty, holding, cfg)
    cycle = rule.estimate.cfg.cycle
    if history is not None:
        sales, flags = (np.asarray(v) for v in history)
        if sales.shape != flags.shape or sales.ndim != 2 or len(sales) != n:
            raise ValueError(f"estimated CBS: history must be (sales, stock-out) arrays of ({n}, H)")
        for j in range(sales.shape[1]):
            rule.estimate.observe(sales[:, j], flags[:, j] > 0.5, (phase0 - sales.shape[1] + j) % cycle)
        rule._retune(np.arange(n))
    batch = LostSalesBatch(n, lead_time, penalty, holding, max_lead_time=max(lead_time, 1))
    profit = np.zeros(n)
    prefix = {}
    for t in range(horizons[-1]):
        ph = (phase0 + t) % cycle
        out = batch.step(rule.order(batch.position, ph), d[:, t])
        rule.observe(out.sales, out.stockout, ph)
        profit += out.profit
        if t + 1 in horizons:
            prefix[t + 1] = profit / (t + 1)
    return prefix
