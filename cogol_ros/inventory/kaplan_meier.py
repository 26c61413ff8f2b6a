"""The product-limit (Kaplan-Meier) estimate of a demand distribution from censored sales, per trajectory.

A period's observation is its sales x and whether it was a stock-out: without a stock-out demand was x (an
event at x); with one, demand was at least x (censored: D >= x, i.e. D > x - 1, since demand may have been
exactly the stock). The hazard P(D = v | D >= v) is estimated by e_v / R_v, e_v the events at v and R_v the
observations known to be v or more and whether they are v: the events at v or above and the stock-outs above
v; then P(D > v) = prod_{u <= v} (1 - e_u / R_u). (Counting a stock-out at
x as surviving x, the usual convention for censoring times, overstates demand: a day that sold exactly its
stock would never count as demand x.) Past the last value with anyone at risk the data say nothing; the mass
left there is put one unit above it, at the censored maximum itself (the least the data allow; `pmf`). Counts
are kept per row, so N trajectories learn at once.
"""
from __future__ import annotations

import numpy as np


class KaplanMeier:
    """Event and censoring counts of N trajectories over demand values 0..support - 1 (larger sales are
    counted at the top value)."""

    def __init__(self, n: int, support: int = 512):
        if n < 1 or support < 2:
            raise ValueError(f"Kaplan-Meier: needs n >= 1 rows and support >= 2 values, got {n}, {support}")
        self.n, self.support = int(n), int(support)
        self.events = np.zeros((self.n, self.support), dtype=np.int64)
        self.censored = np.zeros((self.n, self.support), dtype=np.int64)
        self.top = -1
        """The largest value counted in any row (-1: none)."""

    def add(self, sales, stockout, rows=None) -> None:
        """One observation per row (or per row of `rows`): sales (integers >= 0) and stock-out flags."""
        rows = np.arange(self.n) if rows is None else np.asarray(rows)
        x = np.asarray(sales)
        flag = np.asarray(stockout, dtype=bool)
        if x.shape != rows.shape or flag.shape != rows.shape or np.any(x < 0):
            raise ValueError(f"Kaplan-Meier: sales and stock-out flags must be ({len(rows)},), sales >= 0")
        v = np.minimum(x.astype(np.int64), self.support - 1)
        np.add.at(self.censored, (rows[flag], v[flag]), 1)
        np.add.at(self.events, (rows[~flag], v[~flag]), 1)
        if v.size:
            self.top = max(self.top, int(v.max()))

    def head(self) -> "KaplanMeier":
        """The same estimate over the values 0..top + 1 only (top: the largest value counted in any row), as
        views of the counts: no value above holds mass (`pmf` puts a row's tail one unit above its last value
        at risk), so its `pmf` is the first columns of this one's at a fraction of the cost."""
        width = min(self.support, self.top + 2)
        if width >= self.support or width < 2:
            return self
        view = object.__new__(KaplanMeier)
        view.n, view.support = self.n, width
        view.events, view.censored, view.top = self.events[:, :width], self.censored[:, :width], self.top
        return view

    @property
    def num_events(self) -> np.ndarray:
        """Uncensored observations per row (N,)."""
        return self.events.sum(-1)

    def _at_risk(self) -> np.ndarray:
        """R_v: events at v or above plus stock-outs above v (N, support)."""
        events_above = np.cumsum(self.events[:, ::-1], axis=1)[:, ::-1]
        censored_above = np.cumsum(self.censored[:, ::-1], axis=1)[:, ::-1]
        return events_above + np.concatenate([censored_above[:, 1:], np.zeros((self.n, 1), np.int64)], axis=1)

    def survival(self) -> np.ndarray:
        """P(D > v) for v = 0..support - 1, per row (N, support); rows without observations are all ones."""
        at_risk = self._at_risk()
        hazard = np.divide(self.events, at_risk, out=np.zeros(self.events.shape), where=at_risk > 0)
        return np.cumprod(1.0 - hazard, axis=1)

    def pmf(self) -> np.ndarray:
        """The estimated P(D = v), v = 0..support - 1 (N, support), each row summing to one: the mass the data
        leave past the last value anyone is at risk at sits one unit above it (at the top value if that is the
        top). A row with no informative observation has no estimate (a point mass at 0 here): check
        `num_events`."""
        at_risk = self._at_risk()
        surv = self.survival()
        pmf = -np.diff(np.concatenate([np.ones((self.n, 1)), surv], axis=1), axis=1)
        risky = at_risk > 0
        last = np.where(risky.any(-1), self.support - 1 - np.argmax(risky[:, ::-1], axis=1), -1)
        rows = np.arange(self.n)
        rest = np.where(last >= 0, surv[rows, np.maximum(last, 0)], 1.0)  # P(D > last)
        pmf *= np.arange(self.support)[None, :] <= last[:, None]
        pmf[rows, np.minimum(last + 1, self.support - 1)] += rest
        return np.clip(pmf, 0.0, None)
