"""The live warehouse KPIs without ROS: the `warehouse` topic's layout and the per-episode accumulator.

The sim publishes, after each inventory day, the day's per-SKU terms on `warehouse` (JointState, name
`<term>.sku<i>`, position = units, term-major: every SKU's sales, then demand, lost_units, arrived,
ordered, on_hand) with the step's stamp and episode tag, and the money terms on `reward`. `LiveKPI` pairs
the two by stamp, feeds `cogol_ros.inventory.kpi.InventoryKPI` one day at a time, starts afresh when the episode tag
changes, and gives the `kpi` message's names and values: fill rate and cycle service level per SKU, then
the episode's pooled figures so far.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Sequence

import numpy as np

from cogol_ros.deploy.contract import Rejected
from cogol_ros.envs.warehouse_message import WAREHOUSE_TERMS, warehouse_names  # the sim's message
from cogol_ros.inventory.kpi import COST_TERMS, InventoryKPI

KPI_PER_SKU = ("fill_rate", "cycle_service_level")
KPI_POOLED = ("profit", "fill_rate", "cycle_service_level", "mean_on_hand")


def kpi_names(num_skus: int) -> list[str]:
    """`fill_rate.sku0 .. , cycle_service_level.sku0 .., profit, fill_rate, cycle_service_level,
    mean_on_hand, days` (the pooled ones over the SKUs, episode to date)."""
    return [f"{k}.sku{i}" for k in KPI_PER_SKU for i in range(num_skus)] + [*KPI_POOLED, "days"]


def read_warehouse(names: Sequence[str], position: Sequence[float], num_skus: int) -> dict[str, np.ndarray]:
    """A warehouse message as {term: (k,) units}; Rejected("names" or "nonfinite") otherwise."""
    want = warehouse_names(num_skus)
    if sorted(names) != sorted(want) or len(position) != len(want):
        raise Rejected("names", f"warehouse: names {list(names)[:4]}... are not {want[:2]}... ({len(want)} values)")
    values = dict(zip(names, np.asarray(position, dtype=np.float64)))
    if not all(np.isfinite(v) for v in values.values()):
        raise Rejected("nonfinite", "warehouse: NaN or Inf")
    return {t: np.array([values[f"{t}.sku{i}"] for i in range(num_skus)]) for t in WAREHOUSE_TERMS}


def read_money(names: Sequence[str], position: Sequence[float]) -> dict[str, float]:
    """The money terms of a reward message (revenue, ordering_cost, ...); Rejected("names") if one is missing."""
    values = dict(zip(names, position))
    missing = [k for k in COST_TERMS.values() if k not in values]
    if missing:
        raise Rejected("names", f"reward: no {', '.join(missing)} (not an inventory reward)")
    return {k: float(values[k]) for k in COST_TERMS.values()}


class LiveKPI:
    """InventoryKPI of the running episode, fed by (warehouse, reward) pairs of equal stamp."""

    def __init__(self, num_skus: int, pending: int = 100):
        self.num_skus = num_skus
        self.kpi = InventoryKPI(1, num_skus)
        self.tag: str | None = None
        self._pending: OrderedDict[int, dict] = OrderedDict()
        self._max_pending = pending
        self._last_stamp: int | None = None

    def offer(self, part: str, stamp: int, tag: str, value) -> dict[str, float] | None:
        """`part` "warehouse" (read_warehouse) or "reward" (read_money) of the step stamped `stamp`; returns
        the KPIs (name -> value, `kpi_names` order) once both parts of a day are in, else None."""
        if self._last_stamp is not None and stamp <= self._last_stamp and tag == self.tag:
            raise Rejected("stale", f"{part}: stamp {stamp} ns is not after the last day counted")
        slot = self._pending.setdefault(stamp, {"tag": tag})
        if part in slot:
            raise Rejected("duplicate", f"{part}: a second message for step {stamp} ns")
        slot[part] = value
        while len(self._pending) > self._max_pending:
            self._pending.popitem(last=False)
        if "warehouse" not in slot or "reward" not in slot:
            return None
        del self._pending[stamp]
        if tag != self.tag:  # a new episode: the KPIs start afresh
            self.kpi.reset()
            self.tag = tag
        self._last_stamp = stamp
        day = slot["warehouse"]
        info = {k: day[k][None] for k in WAREHOUSE_TERMS if k != "on_hand"}
        info.update({k: np.array([v]) for k, v in slot["reward"].items()})
        self.kpi.add(info, day["on_hand"][None])
        return self.values()

    def values(self) -> dict[str, float]:
        """The KPIs of the episode so far, `kpi_names` order."""
        per_sku, pooled = self.kpi.per_sku(), self.kpi.per_stream()
        out = {f"{k}.sku{i}": float(per_sku[k][0, i]) for k in KPI_PER_SKU for i in range(self.num_skus)}
        out.update({k: float(pooled[k][0]) for k in KPI_POOLED})
        out["days"] = float(self.kpi.days)
        return out
