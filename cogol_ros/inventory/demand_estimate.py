"""A streaming estimate of demand from censored sales, in the SKU's own units: any scale, forgetting, never stuck.

What a warehouse sees each period is its sales and whether it sold out. This estimate turns that stream into
a forecast of demand (a level, a damped trend and a seasonal profile) and the spread of its one-step errors,
for N streams at once, with nothing in absolute units: every statistic is relative to the stream's own level,
so the same settings serve a slow mover at 0.05 a day and a fast one at 10,000.

Three things make it usable on histories as warehouses have them (each pinned by a test):

- **Censoring grows the estimate.** A sold-out period says demand was at least the sales. It enters as
  E[D | D >= sales] under the current forecast (a truncated normal's mean, its spread floored at a tenth of the
  level and at the Poisson sd), which is above the sales; and in a run of k sold-out periods as at least
  sales x (1 + growth)^(k - 1). So while every period sells out, the estimate grows (geometrically once the
  change detector restarts it), and an order sized from it grows too: it cannot get stuck at a prior.
- **Forgetting.** Level and trend are Holt's exponential smoothing (weights 1/n for the first periods, so a cold
  start averages; then `alpha`, slower for slow movers: at least `min_events` expected sales in the memory). A
  two-sided CUSUM on the standardised errors (clipped at 3 sd) raises an alarm after a level shift; the level
  then restarts from the observations since the CUSUM last stood at zero. `last_alarm` and `alarms` let an
  evaluation measure the detection delay.
- **Seasonality.** With a cycle (7 for a weekly pattern of daily data), a multiplicative profile per phase,
  smoothed and shrunk toward 1 until each phase has been seen a few times.

The forecast of the next L + 1 periods and its variance (`lead_demand`) is what a base-stock rule or a learned
order needs (`inventory.estimated_cbs`, `inventory.scaled_hindsight`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import special


@dataclass(frozen=True)
class EstimateConfig:
    """How the estimate learns (unitless: nothing here depends on the demand's scale)."""

    prior_mean: float = 12.0
    """The level before any sale (a cold start's guess; censoring corrects it upward, sales downward)."""
    memory: float = 300.0
    """Effective window of the level's smoothing, periods (alpha = 2 / (memory + 1))."""
    min_events: float = 12.0
    """A slow mover's level averages over at least this many expected units of demand (its alpha is at most
    level / min_events), so one sale of a 0.05-a-day item does not move it twenty-fold."""
    trend: float = 0.1
    """Holt's trend gain (beta); 0: no trend."""
    damping: float = 0.95
    """The trend's damping per period ahead (phi)."""
    growth: float = 0.25
    """In a run of k sold-out periods (that sold something), a period counts as at least sales x (1 + growth)^(k - 1):
    a geometric search for the scale (a rule with lead time L uses growth / (L + 1): its orders answer L + 1
    periods later)."""
    cv_floor: float = 0.1
    """The spread used to impute censored periods is at least this fraction of the level."""
    cusum_k: float = 0.5
    cusum_h: float = 8.0
    """The change detector: a two-sided CUSUM with allowance k and threshold h (in sd of the one-step error)."""
    restart_min: int = 4
    """An alarm restarts the level from at least this many recent periods."""
    cycle: int = 1
    """Phases of a seasonal cycle (1: none; 7: a week of days)."""
    profile_memory: float = 8.0
    """Effective window of the seasonal profile, in cycles."""
    ring: int = 32
    """Recent periods kept for a restart."""

    def __post_init__(self):
        checks = {"prior_mean": self.prior_mean > 0, "memory": self.memory >= 1, "min_events": self.min_events > 0,
                  "trend": 0 <= self.trend < 1, "damping": 0 <= self.damping <= 1, "growth": self.growth >= 0,
                  "cv_floor": self.cv_floor > 0, "cusum_k": self.cusum_k >= 0, "cusum_h": self.cusum_h > 0,
                  "restart_min": self.restart_min >= 1, "cycle": int(self.cycle) == self.cycle and self.cycle >= 1,
                  "profile_memory": self.profile_memory >= 1, "ring": self.ring >= self.restart_min}
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"EstimateConfig: invalid {', '.join(bad)} ({', '.join(f'{k}={getattr(self, k)!r}' for k in bad)})")


def truncated_mean(mean: np.ndarray, sd: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """E[D | D >= lower] for D ~ N(mean, sd^2), computed stably (the inverse Mills ratio via erfcx)."""
    a = (lower - mean) / sd
    mills = np.sqrt(2.0 / np.pi) / special.erfcx(a / np.sqrt(2.0))
    return np.maximum(mean + sd * mills, lower)


class CensoredDemand:
    """N streams' demand estimates from their sales and stock-out flags (`observe` once per period)."""

    def __init__(self, n: int, cfg: EstimateConfig | None = None):
        if int(n) != n or n < 1:
            raise ValueError(f"censored demand: needs n >= 1 streams, got {n}")
        self.n, self.cfg = int(n), cfg or EstimateConfig()
        self.growth = np.full(self.n, self.cfg.growth)
        """Per stream (a policy with lead time L sets growth / (L + 1): its orders answer L + 1 periods later)."""
        self.reset()

    def reset(self, idx=None) -> None:
        """Forget streams `idx` (all by default): back to the prior."""
        c, n = self.cfg, self.n
        if idx is None:
            self.level = np.full(n, c.prior_mean)
            self.slope = np.zeros(n)
            self.var = np.full(n, c.prior_mean)  # one-step error variance (Poisson-like prior)
            self.count = np.zeros(n)
            self.profile = np.ones((n, c.cycle))
            self.phase_count = np.zeros((n, c.cycle))
            self.run = np.zeros(n, dtype=np.int64)
            self.cusum = np.zeros((n, 2))
            self.since_zero = np.zeros(n, dtype=np.int64)
            self.recent = np.zeros((n, c.ring))
            self.t = np.zeros(n, dtype=np.int64)
            self.alarms = np.zeros(n, dtype=np.int64)
            self.last_alarm = np.full(n, -1, dtype=np.int64)
            self.stockouts = np.zeros(n)
            self.largest = np.zeros(n)
            return
        fresh = CensoredDemand(len(np.atleast_1d(np.arange(n)[idx])), c)
        for name, value in vars(fresh).items():
            if isinstance(value, np.ndarray) and name != "growth":
                getattr(self, name)[idx] = value

    # the forecast -------------------------------------------------------------------------------------------
    def mean_ahead(self, phase, steps: int) -> np.ndarray:
        """The forecast mean of the next `steps` periods (N, steps), the first being the period at `phase`."""
        phase = np.broadcast_to(np.asarray(phase, dtype=np.int64), (self.n,))
        j = np.arange(steps)[None, :]
        phi = self.cfg.damping
        cum = np.cumsum(phi ** np.arange(1, steps + 1))[None, :] if phi > 0 else np.zeros((1, steps))
        base = np.maximum(self.level[:, None] + cum * self.slope[:, None], 0.0)
        return base * self.profile[np.arange(self.n)[:, None], (phase[:, None] + j) % self.cfg.cycle]

    def spread(self) -> np.ndarray:
        """The one-step error sd relative to the level (N,): a unitless coefficient of variation."""
        return np.sqrt(self.var) / np.maximum(self.level, 1e-9)

    def lead_demand(self, phase, lead_time) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of demand over the L + 1 periods an order placed now covers, per stream (L per
        stream)."""
        lead = np.broadcast_to(np.asarray(lead_time, dtype=np.int64), (self.n,))
        steps = int(lead.max()) + 1
        ahead = self.mean_ahead(phase, steps)
        within = np.arange(steps)[None, :] <= lead[:, None]
        mean = (ahead * within).sum(-1)
        rel = ahead / np.maximum(self.level[:, None], 1e-9)
        var = (self.var[:, None] * rel ** 2 * within).sum(-1)
        return mean, np.maximum(var, 1e-12)

    # learning -----------------------------------------------------------------------------------------------
    def observe(self, sales, stockout, phase=0) -> np.ndarray:
        """Take in one period's sales (N,) and stock-out flags (N,) of the period at `phase`; returns the demand
        it counted (the sales, or the imputed demand of a sold-out period)."""
        c = self.cfg
        x = np.asarray(sales, dtype=np.float64)
        out = np.asarray(stockout, dtype=bool)
        if x.shape != (self.n,) or out.shape != (self.n,) or not np.all(np.isfinite(x)) or np.any(x < 0):
            raise ValueError(f"censored demand: sales must be finite, >= 0 and ({self.n},), stock-out flags "
                             f"({self.n},); got {x.shape}, {out.shape}")
        phase = np.broadcast_to(np.asarray(phase, dtype=np.int64), (self.n,)) % c.cycle
        rows = np.arange(self.n)
        prof = self.profile[rows, phase]
        forecast = self.mean_ahead(phase, 1)[:, 0]
        sd = np.maximum.reduce([np.sqrt(self.var) * prof, c.cv_floor * forecast, np.sqrt(np.maximum(forecast, 1e-12))])
        # a sold-out period that sold nothing (an empty shelf) says only D >= 0: it teaches nothing
        learn = ~(out & (x <= 0))
        self.run = np.where(out, self.run + learn, 0)
        floor = x * (1.0 + self.growth) ** np.minimum(np.maximum(self.run - 1, 0), 200)
        imputed = np.where(out, np.maximum(truncated_mean(forecast, sd, x), floor), x)
        y = imputed / np.maximum(prof, 1e-9)  # deseasonalised
        base = np.maximum(self.level + c.damping * self.slope, 0.0)
        err = y - base
        count = self.count + learn
        alpha = np.maximum(1.0 / np.maximum(count, 1), np.minimum(2.0 / (c.memory + 1.0), np.maximum(base, 1e-9) / c.min_events))
        alpha = np.where(learn, np.minimum(alpha, 1.0), 0.0)
        first = learn & (count == 1)
        level = np.where(first, y, np.maximum(base + alpha * err, 0.0))
        slope = np.where(count > 10, c.damping * self.slope + c.trend * alpha * err, 0.0)
        bound = 0.05 * level
        self.slope = np.where(learn, np.clip(slope, -bound, bound), self.slope)
        # the spread learns from uncensored periods only (an imputed value's error is the model's, not the data's)
        # and a sold-out one counts E[(D - f)^2 | D >= sales] under the normal it was imputed with
        a = (x - forecast) / sd
        mills = np.sqrt(2.0 / np.pi) / special.erfcx(a / np.sqrt(2.0))
        sq = np.where(out, (sd / np.maximum(prof, 1e-9)) ** 2 * np.maximum(1.0 + a * mills, 0.0) + 0.0 * err, err ** 2)
        gain = np.where(learn, np.maximum(alpha, 1.0 / (count + 1)), 0.0)
        self.var = np.where(first, np.maximum(self.var * (y / c.prior_mean) ** 2, (c.cv_floor * y) ** 2),
                            self.var + gain * (sq - self.var))
        self.var = np.maximum(self.var, 1e-12)
        self.level, self.count = level, count
        # seasonal profile (ratio of this period's demand to the level), shrunk toward 1 by the phase's count
        if c.cycle > 1:
            r = rows[learn]
            ph = phase[learn]
            self.phase_count[r, ph] += 1
            ratio = imputed[learn] / np.maximum(self.level[learn], 1e-9)
            g = np.maximum(1.0 / (self.phase_count[r, ph] + 2.0), 1.0 / c.profile_memory)
            self.profile[r, ph] += g * (np.clip(ratio, 0.0, 10.0) - self.profile[r, ph])
            self.profile /= np.maximum(self.profile.mean(-1, keepdims=True), 1e-9)
        # change detection: restart the level from the periods since the CUSUM last stood at zero
        r = rows[learn]
        self.recent[r] = np.roll(self.recent[r], -1, axis=1)
        self.recent[r, -1] = y[learn]
        # a sold-out period is evidence of more demand only as far as its sales exceed the forecast
        seen = np.where(out, np.maximum(x / np.maximum(prof, 1e-9) - base, 0.0), err)
        # (the first periods are measured against the prior, in absolute units: not evidence of a change)
        z = np.where(learn & (count > c.restart_min), np.clip(seen / np.maximum(np.sqrt(self.var), 1e-9), -3.0, 3.0), 0.0)
        self.cusum[:, 0] = np.maximum(0.0, self.cusum[:, 0] + np.where(learn, z - c.cusum_k, 0.0))
        self.cusum[:, 1] = np.maximum(0.0, self.cusum[:, 1] + np.where(learn, -z - c.cusum_k, 0.0))
        self.since_zero = np.where(self.cusum.max(-1) > 0, self.since_zero + learn, 0)
        alarm = (self.cusum.max(-1) > c.cusum_h) & (self.count > c.restart_min)
        if alarm.any():
            k = np.clip(self.since_zero[alarm], c.restart_min, c.ring)
            window = np.arange(c.ring)[None, :] >= (c.ring - k)[:, None]
            vals = self.recent[alarm]
            mean = (vals * window).sum(-1) / k
            var = (((vals - mean[:, None]) * window) ** 2).sum(-1) / np.maximum(k - 1, 1)
            self.level[alarm] = mean
            self.slope[alarm] = 0.0
            self.count[alarm] = k
            self.var[alarm] = np.maximum(var, np.maximum((c.cv_floor * mean) ** 2, 1e-12))
            self.cusum[alarm] = 0.0
            self.since_zero[alarm] = 0
            self.alarms[alarm] += 1
            self.last_alarm[alarm] = self.t[alarm]
        self.stockouts += out
        self.largest = np.maximum(self.largest, x)
        self.t += 1
        return imputed

    def features(self, phase, lead_time) -> np.ndarray:
        """Unitless statistics of each stream (N, FEATURES) for a learned order: the spread, the trend per period
        and the seasonal ratio of the coming L + 1 periods (relative to the level), log of the observations seen,
        the share of sold-out periods, the current run of sold-out periods, and how granular demand is (a slow
        mover's level in units, squashed to [0, 1))."""
        lead = np.broadcast_to(np.asarray(lead_time, dtype=np.int64), (self.n,))
        mean, _ = self.lead_demand(phase, lead)
        lvl = np.maximum(self.level, 1e-9)
        seasonal = mean / (lvl * (lead + 1)) - 1.0
        return np.column_stack([
            np.minimum(self.spread(), 5.0), np.clip(self.slope / lvl * 10.0, -3.0, 3.0), np.clip(seasonal, -3.0, 3.0),
            np.log1p(self.count) / 8.0, self.stockouts / np.maximum(self.t, 1), np.minimum(self.run, 10) / 10.0,
            1.0 / (1.0 + lvl)])


FEATURES = 7
"""The columns of `CensoredDemand.features`."""
