"""The standard lost-sales inventory problem, batched over trajectories (numpy): the field's benchmark.

One item, periodic review, lead time L (0 to MAX_LEAD_TIME periods), unmet demand lost. A period t:

1. the order placed L periods ago arrives (it is already in `onhand` when the period's state is read);
2. the new order q_t is placed, on the inventory position (on hand plus in transit); with L = 0 it is on the
   shelf at once, otherwise it arrives at the start of period t + L;
3. demand d_t occurs: sales = min(on hand, d_t), lost = d_t - sales;
4. cost h x (on hand after sales) + p x lost is counted (before the next arrival).

The profit form p x sales - h x on hand differs from minus the cost by p x d_t, which no policy changes, so it
ranks policies the same. Everything is integer (demand, orders, stock). Every row of the batch has its own L,
p and h (one learner over many instances); the pipeline is padded to `max_lead_time`: `pipeline[:, j]` arrives
at the start of period t + 1 + j, and rows with a shorter L keep zeros in the slots they do not use.

Common random numbers: demand is an input to `step`, not drawn inside, so a demand matrix drawn once per seed
(`DemandModel.sample`) gives every policy the same demand. What a warehouse observes is `Outcome.sales` and
`Outcome.stockout` (no stock left after the period's sales, so demand may have been larger: a censored
observation); true demand is `Outcome.demand`, for evaluation.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

MAX_LEAD_TIME = 10
"""The env's default padding of the pipeline (its state has max_lead_time + 3 channels)."""
LEAD_TIME_LIMIT = 30
"""The longest lead time the simulator takes (a batch's `max_lead_time` may be up to this)."""


class Outcome(NamedTuple):
    """What one period did, per row."""

    demand: np.ndarray
    sales: np.ndarray
    lost: np.ndarray
    stockout: np.ndarray
    """True when no stock is left after the sales: the sales are a lower bound on demand (censored)."""
    onhand: np.ndarray
    """On hand at the end of the period (after sales, before the next arrival)."""
    ordered: np.ndarray
    cost: np.ndarray
    """h x onhand + p x lost."""
    profit: np.ndarray
    """p x sales - h x onhand (= p x demand - cost)."""


def capped_base_stock(level, position, cap=None):
    """The order of capped base-stock (the literature's CBS: order up to `level`, at most `cap` a period):
    min(max(level - position, 0), cap), elementwise; `cap` None: plain base-stock. Integer inputs give integer
    orders. Every lost-sales rule and learned model of this project orders through it (the learners output the
    level and the cap)."""
    q = np.maximum(np.asarray(level) - np.asarray(position), 0)
    return q if cap is None else np.minimum(q, cap)


class LostSalesState(NamedTuple):
    """The lost-sales env's state vector read by meaning (`lost_sales_env.state_names`: on hand, the padded
    pipeline, then L, p, h), per row."""

    stock: np.ndarray
    """(n, max_lead_time) on hand, then every order in transit."""
    lead_time: np.ndarray
    """(n,) int64 L."""
    penalty: np.ndarray
    holding: np.ndarray

    @property
    def position(self) -> np.ndarray:
        """(n,) inventory position: on hand plus everything in transit."""
        return self.stock.sum(-1)


def read_state(state) -> LostSalesState:
    """The parts of a batch of lost-sales env states (n, max_lead_time + 3)."""
    s = np.atleast_2d(np.asarray(state, dtype=np.float64))
    return LostSalesState(s[:, :-3], np.rint(s[:, -3]).astype(np.int64), s[:, -2], s[:, -1])


def _per_row(value, n: int, name: str, integer: bool = False) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy() if np.ndim(value) <= 1 else None
    if arr is None or not np.all(np.isfinite(arr)):
        raise ValueError(f"lost sales: {name} must be finite, a scalar or one value per row ({n}), got {value!r}")
    if integer:
        if np.any(arr != np.rint(arr)):
            raise ValueError(f"lost sales: {name} must be integers, got {value!r}")
        return arr.astype(np.int64)
    return arr


class LostSalesBatch:
    """n lost-sales systems stepped together; `reset` starts them cold (no stock, nothing in transit)."""

    def __init__(self, n: int, lead_time, lost_sales_penalty, holding_cost=1.0, max_lead_time: int = MAX_LEAD_TIME):
        if int(n) != n or n < 1:
            raise ValueError(f"lost sales: the batch needs n >= 1 rows, got {n}")
        if int(max_lead_time) != max_lead_time or not 0 <= max_lead_time <= LEAD_TIME_LIMIT:
            raise ValueError(f"lost sales: max_lead_time must be an integer in 0..{LEAD_TIME_LIMIT}, got {max_lead_time}")
        self.n, self.max_lead_time = int(n), int(max_lead_time)
        self.lead_time = _per_row(lead_time, self.n, "lead_time", integer=True)
        if np.any((self.lead_time < 0) | (self.lead_time > self.max_lead_time)):
            raise ValueError(f"lost sales: lead times must be in 0..{self.max_lead_time} (max_lead_time), "
                             f"got {np.unique(self.lead_time).tolist()}")
        self.penalty = _per_row(lost_sales_penalty, self.n, "lost_sales_penalty")
        self.holding = _per_row(holding_cost, self.n, "holding_cost")
        if np.any(self.penalty <= 0) or np.any(self.holding <= 0):
            raise ValueError("lost sales: the lost-sales penalty p and the holding cost h must be > 0")
        self._rows = np.arange(self.n)
        self.reset()

    def reset(self, idx: np.ndarray | None = None) -> None:
        """Cold start of rows `idx` (all by default): nothing on hand, nothing in transit, period 0."""
        if idx is None:
            self.onhand = np.zeros(self.n, dtype=np.int64)
            self.pipeline = np.zeros((self.n, max(self.max_lead_time, 1)), dtype=np.int64)
            self.t = np.zeros(self.n, dtype=np.int64)
        else:
            self.onhand[idx] = 0
            self.pipeline[idx] = 0
            self.t[idx] = 0

    def set_state(self, onhand, pipeline) -> None:
        """Start from a given state: on hand (n,), and in transit (n, max_lead_time - 1), slot j arriving in
        j + 1 periods (slots at or beyond a row's L - 1 must be 0)."""
        onhand = np.asarray(onhand)
        pipe = np.asarray(pipeline)
        width = max(self.max_lead_time - 1, 0)
        if onhand.shape != (self.n,) or pipe.shape != (self.n, width) or np.any(onhand < 0) or np.any(pipe < 0):
            raise ValueError(f"lost sales: a state is on hand ({self.n},) and pipeline ({self.n}, {width}), "
                             f"all >= 0; got {onhand.shape} and {pipe.shape}")
        unused = np.arange(width)[None, :] >= np.maximum(self.lead_time - 1, 0)[:, None]
        if np.any(pipe[unused] != 0):
            raise ValueError("lost sales: a row's pipeline has orders in slots its lead time does not use")
        self.onhand = onhand.astype(np.int64).copy()
        self.pipeline[:, :width] = pipe
        self.pipeline[:, width:] = 0

    @property
    def position(self) -> np.ndarray:
        """Inventory position: on hand plus everything in transit (n,)."""
        return self.onhand + self.pipeline.sum(-1)

    def in_transit(self) -> np.ndarray:
        """The orders in transit (n, max_lead_time - 1): slot j arrives at the start of period t + 1 + j."""
        return self.pipeline[:, :max(self.max_lead_time - 1, 0)].copy()

    def features(self) -> np.ndarray:
        """What a learner over many instances sees of the state: on hand, the padded pipeline, L, p, h
        (n, max_lead_time + 3)."""
        return np.column_stack([self.onhand, self.in_transit(), self.lead_time, self.penalty,
                                self.holding]).astype(np.float64)

    def step(self, orders, demand) -> Outcome:
        """Place `orders` (n,) and meet `demand` (n,) (both integers >= 0); the period ends and the orders due
        next period arrive."""
        q = np.asarray(orders)
        d = np.asarray(demand)
        if q.shape != (self.n,) or d.shape != (self.n,):
            raise ValueError(f"lost sales: orders and demand must be ({self.n},), got {q.shape} and {d.shape}")
        if not (np.issubdtype(q.dtype, np.integer) or np.all(q == np.rint(q))) or np.any(q < 0):
            raise ValueError("lost sales: orders must be integers >= 0")
        if not (np.issubdtype(d.dtype, np.integer) or np.all(d == np.rint(d))) or np.any(d < 0):
            raise ValueError("lost sales: demand must be integers >= 0")
        q = q.astype(np.int64)
        d = d.astype(np.int64)
        now = self.lead_time == 0
        self.onhand = self.onhand + np.where(now, q, 0)
        later = ~now
        self.pipeline[self._rows[later], self.lead_time[later] - 1] += q[later]
        sales = np.minimum(self.onhand, d)
        lost = d - sales
        self.onhand = self.onhand - sales
        stockout = self.onhand == 0
        cost = self.holding * self.onhand + self.penalty * lost
        profit = self.penalty * sales - self.holding * self.onhand
        outcome = Outcome(d.copy(), sales, lost, stockout, self.onhand.copy(), q.copy(), cost, profit)
        self.onhand = self.onhand + self.pipeline[:, 0]
        self.pipeline[:, :-1] = self.pipeline[:, 1:]
        self.pipeline[:, -1] = 0
        self.t = self.t + 1
        return outcome
