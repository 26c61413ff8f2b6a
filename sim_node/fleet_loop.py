"""The fleet sim's day loop without ROS: a company's series stepped as one `FleetPlant`, day by day.

The fleet sim node (`sim_node.fleet_sim`) only turns these calls into messages (`cogol_ros.deploy.fleet_contract`)
and back, so what it does is unit-tested here and equals the offline `cogol_ros.inventory.fleet.fleet_replay` of the
same company by construction: slot j is column j of the `CompanyHistory`; on day t the slots whose series starts
(active[t] and not active[t-1]) join (a cold plant row; the agent resets their streams when it hears the new series
set), the slots whose series ended leave; then the state and situation of every slot go out, the orders come back,
and the plant steps with the day's demand (the history's, or a feed's).

A feed value that is bad for one series (non-finite or negative) holds that series for the day: its safe order
(nothing), no demand, counted (`held`) and logged by the node; the other series step as if nothing happened.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cogol_ros.deploy.fleet_contract import FleetKPIs, SeriesSet, membership_change

DEMAND_SOURCES = ("history", "feed")


@dataclass(frozen=True)
class FleetSimConfig:
    """The fleet sim node's parameters."""

    fleet: str = ""
    """The company: a CSV of (date, warehouse, sku, quantity) rows (`cogol_ros.data.company.company_history`), or
    generate:WAREHOUSES,SKUS,DAYS[,SEED[,JOINS[,LEAVES]]] for `generate_company`."""
    days: int = 0
    """Days to run from the first; 0: the whole history."""
    lead_time: int = 2
    """Lead time L of every series (days)."""
    holding_cost: float = 0.05
    """h per unit on hand at the end of a day."""
    penalty: float = 0.6
    """p per unit of demand lost."""
    warmup: int = 28
    """Days of each series' own start played but not scored in the KPIs."""
    max_lead_time: int = 30
    """Pipeline slots of the agent's state (its max_lead_time): the fleet_state channels."""
    demand_source: str = "history"
    """history: the company's quantities; feed: each day's fleet_demand message (a feed node, or the user's)."""
    cycle: int = 1
    """The situation's cycle length (days; 1: none), as `fleet_replay`'s `cycle`."""
    action_timeout: float = 30.0
    """Seconds a day waits for its orders (and its feed) before every series gets the safe order."""
    start_timeout: float = 0.0
    """Seconds to wait at start for an agent (0: for ever)."""

    RANGES = {"days": (0, 10**9), "lead_time": (0, 30), "warmup": (0, 10**6), "max_lead_time": (1, 30), "cycle": (1, 366),
              "action_timeout": (1e-3, 3600.0), "start_timeout": (0.0, 1e9)}

    def __post_init__(self):
        if not self.fleet:
            raise ValueError("parameter fleet is required: a company CSV or generate:W,S,D[,SEED[,JOINS[,LEAVES]]]")
        if self.demand_source not in DEMAND_SOURCES:
            raise ValueError(f"demand_source must be one of {', '.join(DEMAND_SOURCES)}, got {self.demand_source!r}")
        if self.lead_time > self.max_lead_time:
            raise ValueError(f"lead_time {self.lead_time} is longer than the agent's pipeline (max_lead_time "
                             f"{self.max_lead_time})")
        self.economics()

    def economics(self):
        from cogol_ros.inventory.history_replay import Economics

        return Economics(lead_time=int(self.lead_time), holding_cost=float(self.holding_cost),
                         penalty=float(self.penalty), warmup=int(self.warmup))

    @classmethod
    def from_params(cls, p: dict[str, Any]) -> "FleetSimConfig":
        p = dict(p)
        for name in ("holding_cost", "penalty", "action_timeout", "start_timeout"):
            if isinstance(p.get(name), int) and not isinstance(p[name], bool):
                p[name] = float(p[name])
        return cls(**p)


def load_company(spec: str):
    """The `CompanyHistory` of a `fleet` parameter: generate:W,S,D[,SEED[,JOINS[,LEAVES]]] or a CSV path."""
    from cogol_ros.data import company

    if spec.startswith("generate:"):
        try:
            nums = [int(v) for v in spec[len("generate:"):].split(",")]
        except ValueError:
            raise ValueError(f"fleet {spec!r}: generate:WAREHOUSES,SKUS,DAYS[,SEED[,JOINS[,LEAVES]]], integers") from None
        if not 3 <= len(nums) <= 6:
            raise ValueError(f"fleet {spec!r}: generate:WAREHOUSES,SKUS,DAYS[,SEED[,JOINS[,LEAVES]]]")
        names = ("warehouses", "skus", "days", "seed", "joins", "leaves")
        return company.generate_company(**dict(zip(names, nums)))
    return company.company_history(spec)


def state_channels(max_lead_time: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(state, situation) channel names of the lost-sales agents' input (censored observation)."""
    from cogol_ros.envs.lost_sales_env import make_spec

    spec = make_spec(observation="censored", max_lead_time=int(max_lead_time))
    return tuple(spec.state_names), tuple(spec.situation_names)


class FleetLoop:
    """A company's series as one plant, a day at a time: `open_day` (membership, then the batch the agent acts
    on), `close_day` (the orders and the day's demand: the outcome per slot)."""

    def __init__(self, cfg: FleetSimConfig, company=None):
        from cogol_ros.inventory.fleet import FleetPlant, fleet_demand, first_situation

        self.cfg = cfg
        self.company = company if company is not None else load_company(cfg.fleet)
        self.econ = cfg.economics()
        self.ids = tuple(self.company.keys)
        self.capacity = len(self.ids)
        self.days = min(cfg.days or len(self.company.dates), len(self.company.dates))
        self.state_names, self.situation_names = state_channels(cfg.max_lead_time)
        self.plant = FleetPlant(self.capacity, self.econ, cfg.max_lead_time - 1)
        demand, self.imputed, self.rounded = fleet_demand(self.company)
        self.demand = np.ascontiguousarray(demand.T)  # (D, N): a day's row
        self.cycle = int(cfg.cycle)
        self.situation = first_situation(self.capacity, self.cycle)
        self.kpis = FleetKPIs(self.capacity, np.asarray(self.company.warehouse_of), len(self.company.warehouses),
                              self.econ.warmup)
        self.day = 0
        self.version = 0
        self.series: SeriesSet | None = None
        self._active: np.ndarray | None = None
        self.active_idx = np.zeros(0, dtype=np.int64)

    @property
    def finished(self) -> bool:
        return self.day >= self.days

    def date(self, day: int | None = None) -> str:
        return self.company.dates[self.day if day is None else day].isoformat()

    def open_day(self) -> tuple[SeriesSet | None, np.ndarray]:
        """Today's membership (a new `SeriesSet` where a series joined or left, else None) and the batch the agent
        acts on: (capacity, state channels + situation channels), every slot (inactive ones as the plant has them)."""
        now = np.asarray(self.company.active[self.day], dtype=bool)
        joined, left = membership_change(self._active, now)
        if len(left):
            self.plant.leave(left)
        if len(joined):
            from cogol_ros.inventory.fleet import first_situation

            self.plant.join(joined)
            self.kpis.join(joined)
            self.situation[joined] = first_situation(len(joined), self.cycle)
        changed = self.series is None or len(joined) or len(left)
        self._active = now
        self.active_idx = np.flatnonzero(now)
        if changed:
            self.version += 1
            self.series = SeriesSet(self.version, self.day, self.ids, tuple(self.active_idx.tolist()),
                                    tuple(self.company.warehouses), self.state_names, self.situation_names,
                                    tuple(joined.tolist()), tuple(left.tolist()),
                                    {"date": self.date(), "days": self.days, "lead_time": self.econ.lead_time,
                                     "penalty": self.econ.penalty, "holding_cost": self.econ.holding_cost,
                                     "warmup": self.econ.warmup, "cycle": self.cycle})
        batch = np.hstack([self.plant.state(), self.situation])
        return (self.series if changed else None), batch

    def close_day(self, orders: np.ndarray | None, demand: np.ndarray | None = None,
                  held: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Step the day: `orders` per slot (None: the safe order everywhere), `demand` per slot (None: the history's),
        `held` the slots held on the safe order with no demand. Returns the outcome per slot (OUTCOME_CHANNELS)."""
        from cogol_ros.inventory.fleet import next_situation

        n = self.capacity
        q = np.zeros(n) if orders is None else np.asarray(orders, dtype=np.float64).copy()
        d = self.demand[self.day].astype(np.float64) if demand is None else np.asarray(demand, dtype=np.float64).copy()
        hold = np.zeros(n, dtype=bool)
        if held is not None and len(held):
            hold[np.asarray(held)] = True
        inactive = ~self._active
        q[inactive | hold] = 0.0
        d[inactive | hold] = 0.0
        o = self.plant.step(q, d)
        self.situation = next_situation(o, self.day, self.cycle)
        zero = inactive
        out = {"sales": o.sales, "demand": o.demand, "lost_units": o.lost, "ordered": o.ordered,
               "on_hand": o.onhand, "profit": o.profit}
        out = {k: np.where(zero, 0.0, np.asarray(v, dtype=np.float64)) for k, v in out.items()}
        after = np.asarray(self.plant.state()[:, 0], dtype=np.float64)  # on hand once the day's arrivals are in
        out["arrived"] = np.where(zero, 0.0, after - out["on_hand"])
        out["held"] = hold.astype(np.float64)
        self.kpis.add(self.active_idx, out)
        self.day += 1
        return out
