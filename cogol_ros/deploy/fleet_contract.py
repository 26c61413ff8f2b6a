"""The fleet topics' layout (issue 34: a company's series through one stack) as pure functions, without rclpy.

A fleet run steps N series (slot j = column j of a `cogol_ros.data.company.CompanyHistory`) as one batch per day.
Every batch travels as a standard `std_msgs/msg/Float64MultiArray` whose layout says what it holds:

    layout.dim[0] = {label: "series@<version>:<day>", size: rows, stride: rows * channels}
    layout.dim[1] = {label: "<channel>,<channel>,...", size: channels, stride: channels}
    data          = rows x channels, row-major (row j = slot j)

`<version>` names the series set it belongs to: the `fleet_series` message (`std_msgs/msg/String`, JSON,
transient-local, so a late joiner gets the current set) with the same version lists the id ("WH/SKU") of every
slot and which slots are active that day. The sim announces a new version whenever a series joins or leaves; a
batch whose version is not the one a node holds waits for that series message (topics are not ordered with
each other). `<day>` is the day index of the run (0 for the first day of the company history).

Topics (msgs_doc/README.md "Fleet"): `fleet_series` (sim), `fleet_state` (sim: the agent's state channels then its
situation channels per slot), `fleet_action` (agent: order, safe per slot), `fleet_demand` (a feed: the day's
demand per slot), `fleet_outcome` (sim: the day's terms per slot), `fleet_kpi` (sim: KPIs to date, one row per
slot, then one per warehouse, then the total). The bytes are packed and read here (`pack_batch`, `read_batch`: plain
little-endian CDR as Fast DDS writes it, `node_runtime.cdr`'s rules), so a 10,000-series batch is one numpy copy
each way; tests/test_fleet_contract.py checks them against rclpy's serializer.
"""
from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from cogol_ros.deploy.contract import Rejected

FORMAT = 1
"""`fleet` field of a series message: this layout's version."""
TOPICS = ("fleet_series", "fleet_state", "fleet_action", "fleet_demand", "fleet_outcome", "fleet_kpi")
ACTION_CHANNELS = ("order", "safe")
"""fleet_action: the order per slot (units) and 1.0 where the agent held the slot on the safe order."""
DEMAND_CHANNELS = ("demand",)
OUTCOME_CHANNELS = ("sales", "demand", "lost_units", "arrived", "ordered", "on_hand", "profit", "held")
"""fleet_outcome: the day's terms per slot (units; profit = p x sales - h x on hand, the literature's form);
held = 1 where the sim held the slot (bad feed value or the agent's safe order). Inactive slots are all 0."""
KPI_CHANNELS = ("profit", "profit_per_day", "fill_rate", "lost_units", "stock_value", "demand", "sales", "days",
                "held_days")
"""fleet_kpi: per row, over its scored days to date: profit (sum), profit per day, fill rate (sales / demand, 1
with no demand), lost units, stock value (mean units on hand a day, what holding is charged on), demand, sales,
days scored, days held. Warehouse and total rows sum their series (profit per day: summed over series; stock
value: summed mean on hand)."""
_LABEL = re.compile(r"^series@(\d+):(-?\d+)$")
_ENCAPSULATION = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")


def batch_label(version: int, day: int) -> str:
    return f"series@{int(version)}:{int(day)}"


def parse_label(label: str) -> tuple[int, int]:
    """(version, day) of a batch's first dimension label, or Rejected "label"."""
    m = _LABEL.match(label)
    if m is None:
        raise Rejected("label", f"layout.dim[0].label {label!r} is not series@<version>:<day>")
    return int(m.group(1)), int(m.group(2))


# -- the series set --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SeriesSet:
    """One version of the fleet's series: every slot's id and which are active (what `fleet_series` carries)."""

    version: int
    day: int
    ids: tuple[str, ...]
    """"WH/SKU" of every slot, slot j = index j (the capacity is len(ids))."""
    active: tuple[int, ...]
    """The slots active from `day` on, ascending."""
    warehouses: tuple[str, ...] = ()
    state_channels: tuple[str, ...] = ()
    situation_channels: tuple[str, ...] = ()
    joined: tuple[int, ...] = ()
    """Slots that join at this version (a fresh plant row and a fresh agent stream)."""
    left: tuple[int, ...] = ()
    """Slots that leave at this version (their stream is freed)."""
    info: dict[str, Any] = field(default_factory=dict)
    """What else the sim says: its date, economics (lead time, penalty, holding, warmup), the company's source."""

    @property
    def capacity(self) -> int:
        return len(self.ids)

    @property
    def channels(self) -> tuple[str, ...]:
        return self.state_channels + self.situation_channels

    def warehouse_of(self) -> np.ndarray:
        """(capacity,) index into `warehouses` of each slot (by the id's part before the last '/')."""
        index = {w: i for i, w in enumerate(self.warehouses)}
        return np.asarray([index[i.rsplit("/", 1)[0]] for i in self.ids], dtype=np.int64)

    def to_json(self) -> str:
        return json.dumps({"fleet": FORMAT, "version": self.version, "day": self.day, "ids": list(self.ids),
                           "active": list(self.active), "warehouses": list(self.warehouses),
                           "state_channels": list(self.state_channels),
                           "situation_channels": list(self.situation_channels), "joined": list(self.joined),
                           "left": list(self.left), "info": self.info}, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "SeriesSet":
        """The series set of a `fleet_series` message, or Rejected "invalid" saying what is wrong."""
        try:
            d = json.loads(text)
            if not isinstance(d, dict) or d.get("fleet") != FORMAT:
                raise ValueError(f"not a fleet series message of format {FORMAT}")
            ids = tuple(str(i) for i in d["ids"])
            out = cls(int(d["version"]), int(d["day"]), ids, tuple(int(j) for j in d["active"]),
                      tuple(str(w) for w in d.get("warehouses", ())), tuple(d.get("state_channels", ())),
                      tuple(d.get("situation_channels", ())), tuple(int(j) for j in d.get("joined", ())),
                      tuple(int(j) for j in d.get("left", ())), dict(d.get("info", {})))
        except (ValueError, KeyError, TypeError) as e:
            raise Rejected("invalid", f"fleet_series: {e}") from None
        bad = [j for j in out.active + out.joined + out.left if not 0 <= j < len(ids)]
        if bad or len(set(ids)) != len(ids):
            raise Rejected("invalid", f"fleet_series v{out.version}: slots {bad[:5]} outside 0..{len(ids) - 1} "
                                      "or repeated ids")
        return out


def series_id(warehouse: str, sku: str) -> str:
    return f"{warehouse}/{sku}"


def membership_change(before: np.ndarray | None, now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(joined slots, left slots) between two active masks (None before: every active slot joins)."""
    now = np.asarray(now, dtype=bool)
    prev = np.zeros_like(now) if before is None else np.asarray(before, dtype=bool)
    return np.flatnonzero(now & ~prev), np.flatnonzero(prev & ~now)


# -- Float64MultiArray bytes ---------------------------------------------------------------------------------

def _string(s: str) -> bytes:
    b = s.encode("utf-8")
    return _U32.pack(len(b) + 1) + b + b"\x00"


def multiarray(dims: Sequence[tuple[str, int, int]], values: np.ndarray, data_offset: int = 0) -> bytes:
    """The CDR bytes of std_msgs/Float64MultiArray(layout(dim=[(label, size, stride), ...], data_offset), data)."""
    out = bytearray(_ENCAPSULATION)
    out += _U32.pack(len(dims))
    for label, size, stride in dims:
        out += bytes(-(len(out) - 4) % 4) + _string(label)
        out += bytes(-(len(out) - 4) % 4) + struct.pack("<II", int(size), int(stride))
    out += bytes(-(len(out) - 4) % 4) + _U32.pack(int(data_offset))
    data = np.ascontiguousarray(values, dtype="<f8").ravel()
    out += _U32.pack(data.size)  # 4-aligned already (every field so far is 4-aligned)
    if data.size:
        out += bytes(-(len(out) - 4) % 8)
    return bytes(out) + data.tobytes()


def read_multiarray(data: bytes) -> tuple[list[tuple[str, int, int]], int, np.ndarray]:
    """(dims, data_offset, data as a read-only float64 view) of a Float64MultiArray's CDR bytes, or Rejected
    "bytes" for bytes that are not one (big-endian CDR included: the stack writes little endian)."""
    try:
        if data[:2] != b"\x00\x01":
            raise ValueError("not little-endian CDR")
        at = 4
        (n,) = _U32.unpack_from(data, at)
        at += 4
        if n > 16:
            raise ValueError(f"{n} dimensions")
        dims = []
        for _ in range(n):
            at += -(at - 4) % 4
            (length,) = _U32.unpack_from(data, at)
            at += 4
            if length < 1 or at + length > len(data) or data[at + length - 1] != 0:
                raise ValueError("a label that is no string")
            label = bytes(data[at:at + length - 1]).decode("utf-8")
            at += length
            at += -(at - 4) % 4
            size, stride = struct.unpack_from("<II", data, at)
            at += 8
            dims.append((label, size, stride))
        at += -(at - 4) % 4
        (offset,) = _U32.unpack_from(data, at)
        at += 4
        (count,) = _U32.unpack_from(data, at)
        at += 4
        if count:
            at += -(at - 4) % 8
        if at + 8 * count > len(data):
            raise ValueError("data shorter than its count")
        values = np.frombuffer(data, "<f8", count, at)
    except (struct.error, ValueError, UnicodeDecodeError, IndexError) as e:
        raise Rejected("bytes", f"not a Float64MultiArray: {e}") from None
    return dims, offset, values


@dataclass(frozen=True)
class Batch:
    """One fleet batch: its series set version, day, channel names and values (rows, channels)."""

    version: int
    day: int
    channels: tuple[str, ...]
    values: np.ndarray


def pack_batch(version: int, day: int, channels: Sequence[str], values: np.ndarray) -> bytes:
    """A batch's Float64MultiArray bytes (the module's layout)."""
    v = np.asarray(values, dtype=np.float64)
    rows, n = v.shape
    if n != len(channels):
        raise ValueError(f"{n} columns for {len(channels)} channels")
    return multiarray([(batch_label(version, day), rows, rows * n), (",".join(channels), n, n)], v)


def read_batch(data: bytes, topic: str, channels: Sequence[str] | None = None, rows: int | None = None) -> Batch:
    """A batch from its bytes, its shape checked (Rejected "layout"), its channels the expected ones in their order
    where given (Rejected "names"). Values are not checked here (`bad_rows`): one bad series is not a bad batch."""
    dims, offset, values = read_multiarray(data)
    if len(dims) != 2 or offset != 0:
        raise Rejected("layout", f"{topic}: expected 2 dimensions (series, channels) and data_offset 0, got "
                                 f"{len(dims)} and {offset}")
    (label, size, stride), (names, n, stride1) = dims
    version, day = parse_label(label)
    got = tuple(names.split(",")) if names else ()
    if len(got) != n or stride1 != n or stride != size * n or values.size != size * n:
        raise Rejected("layout", f"{topic}: dims {dims} do not describe {values.size} values")
    if channels is not None and got != tuple(channels):
        raise Rejected("names", f"{topic}: channels {list(got)[:6]}... are not {list(channels)[:6]}...")
    if rows is not None and size != rows:
        raise Rejected("length", f"{topic}: {size} rows for {rows} slots of series set v{version}")
    return Batch(version, day, got, values.reshape(size, n))


def bad_rows(values: np.ndarray, rows: np.ndarray | None = None, nonnegative: Sequence[int] | None = None) -> np.ndarray:
    """Slots (of `rows`, default all) whose values are non-finite or, in the `nonnegative` columns (default all),
    negative: what a node holds on the safe order instead of letting one series' bad data stop the batch."""
    v = np.asarray(values)
    idx = np.arange(v.shape[0]) if rows is None else np.asarray(rows, dtype=np.int64)
    sub = v[idx]
    bad = ~np.isfinite(sub).all(-1)
    cols = sub if nonnegative is None else sub[:, list(nonnegative)]
    with np.errstate(invalid="ignore"):
        bad |= (cols < 0).any(-1)
    return idx[bad]


# -- KPIs to date ----------------------------------------------------------------------------------------------

class FleetKPIs:
    """KPIs to date per slot, per warehouse and in total (KPI_CHANNELS), from each day's outcome: what the sim
    publishes on `fleet_kpi` and `/diagnostics`. A slot's day is scored from its `warmup`-th active day on (each
    series' own cold start is played, not scored, as `history_replay` does)."""

    def __init__(self, capacity: int, warehouse_of: np.ndarray, warehouses: int, warmup: int):
        self.warehouse_of, self.warehouses, self.warmup = np.asarray(warehouse_of), int(warehouses), int(warmup)
        self.age = np.zeros(capacity, dtype=np.int64)
        """Active days played per slot (reset when a slot joins)."""
        self.sums = {k: np.zeros(capacity) for k in ("profit", "lost_units", "on_hand", "demand", "sales", "days",
                                                     "held_days")}

    def join(self, idx) -> None:
        self.age[idx] = 0
        for v in self.sums.values():
            v[idx] = 0.0

    def add(self, active: np.ndarray, outcome: dict[str, np.ndarray]) -> None:
        """One day: `outcome` per slot (OUTCOME_CHANNELS), `active` the slots that played it."""
        scored = np.zeros(self.age.size, dtype=bool)
        scored[active] = self.age[active] >= self.warmup
        self.age[active] += 1
        s = self.sums
        for k in ("profit", "lost_units", "demand", "sales"):
            s[k] += np.where(scored, outcome[k], 0.0)
        s["on_hand"] += np.where(scored, outcome["on_hand"], 0.0)
        s["days"] += scored
        s["held_days"] += np.where(scored, outcome["held"], 0.0)

    def rows(self) -> np.ndarray:
        """(capacity + warehouses + 1, len(KPI_CHANNELS)): slots, then warehouses, then the total."""
        s = self.sums
        days = s["days"]
        per = {"profit": s["profit"], "lost_units": s["lost_units"], "demand": s["demand"], "sales": s["sales"],
               "days": days, "held_days": s["held_days"],
               "profit_per_day": np.divide(s["profit"], days, out=np.zeros_like(days), where=days > 0),
               "stock_value": np.divide(s["on_hand"], days, out=np.zeros_like(days), where=days > 0)}
        groups = [np.bincount(self.warehouse_of, weights=v, minlength=self.warehouses) for v in per.values()]
        grouped = dict(zip(per, groups))
        total = {k: np.asarray([v.sum()]) for k, v in per.items()}

        def table(t: dict[str, np.ndarray]) -> np.ndarray:
            fill = np.divide(t["sales"], t["demand"], out=np.ones_like(t["demand"]), where=t["demand"] > 0)
            return np.column_stack([fill if k == "fill_rate" else t[k] for k in KPI_CHANNELS])
        return np.vstack([table(per), table(grouped), table(total)])


def kpi_table(rows: np.ndarray, ids: Sequence[str], warehouses: Sequence[str]) -> dict[str, Any]:
    """A fleet_kpi batch as {"total": {...}, "warehouses": {name: {...}}, "series": {id: {...}}}."""
    r = np.asarray(rows)
    n, w = len(ids), len(warehouses)
    if r.shape != (n + w + 1, len(KPI_CHANNELS)):
        raise ValueError(f"fleet_kpi rows {r.shape} do not fit {n} series and {w} warehouses")

    def row(v):
        return {k: float(x) for k, x in zip(KPI_CHANNELS, v)}
    return {"total": row(r[-1]), "warehouses": {name: row(r[n + i]) for i, name in enumerate(warehouses)},
            "series": {sid: row(r[j]) for j, sid in enumerate(ids)}}
