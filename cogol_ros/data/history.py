"""Situation data from a warehouse's demand history: the long format a warehouse system exports.

Input: a CSV with a header and one row per (date, SKU): at least a date column (ISO dates, YYYY-MM-DD),
a SKU column and a quantity column (units sold that day); the names are configurable, other columns
are ignored, rows may come in any order. `from_history` turns it into the `SituationData` of an env with
demand channels and a calendar (inventory):

* SKUs: the ones named, in the order given, else all SKUs of the file, sorted; SKU j is channel
  demand_j. The env's k is the number of SKUs: `num_skus` is set to it, and an explicit `num_skus` in
  the env kwargs must equal it (a checkpoint trained for k SKUs needs exactly k).
* Days: the span all selected SKUs share, from the latest first date to the earliest last date. A day
  inside it without a row for a SKU is an error, unless `fill` is "zero" (no sales: 0) or "previous"
  (the SKU's quantity of the day before).
* Calendar: the phase of each real date in its own year, angle = 2 pi (day_of_year - 1) / days_in_year
  (365, or 366 in a leap year), as calendar_cos = cos(angle), calendar_sin = sin(angle). This is the
  env's encoding exactly (`cogol_ros.envs.inventory.calendar_channels`: angle 2 pi D / 364 for the
  0-based day D, cos then sin, angle 0 on the first day, increasing a day per step), with the real
  year's length for the env's 364 days: 1 January is angle 0 and the phase advances 2 pi / 365 (or
  2 pi / 366) a day, so a year of data is one turn of the circle and the season of a date is where the
  env expects it. (The env's `calendar_day` rounds such a phase to its 364-day grid, so it reads one day
  of a 365-day year, two of a leap year, twice: a shift of at most one day.)
* Windows: sequences of `length` days (default the env's episode length), starting every `stride` days
  (default `length`: no overlap) from the first shared day; days after the last whole window are in none.
* Censored sales: what a warehouse records is sales, and on a day that sold out they understate demand. A
  stock-out column (1/0, true/false, yes/no) or an on-hand column (units left at the end of the day; 0: sold
  out) marks those days: `History.censored` is True on them (a filled day is not a stock-out with fill
  "zero", and copies the day before with "previous"). An env whose situation is the censored observation
  (`--env lost_sales`, one SKU: channels sales, stockout, cycle_length, cycle_position, the cycle
  position counted from 1 January of year 1, so that a 7-day `cycle` is the weekday) gets the flags; an env
  whose channels are demand gets the sales, and a warning says how many days of them are lower bounds. A file
  with neither column cannot tell: `History.warnings` says so (sales then understate demand on unseen
  stock-out days), and `cogol situations from-history` prints it.

Refused, with `SituationDataError` naming the file and the line ("FILE: line N: ..."): a header without
the named columns, rows with the wrong number of cells, dates that do not parse, quantities that are not
numbers; for the selected SKUs also negative or non-finite quantities, a second row for a (date, SKU),
missing days (with fill "error"), SKUs that share no dates, fewer shared days than one window, and
quantities above `outlier_factor` times the SKU's median daily quantity unless `allow_outliers` (the
median of its days with a positive quantity, so intermittent demand with many zero days has a scale).
Rows of SKUs that are not selected must parse but are not otherwise checked.
"""
from __future__ import annotations

import datetime as dt
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from cogol_ros.data.files import _csv_rows
from cogol_ros.data.situations import SituationData, SituationDataError
from cogol_ros.envs import get_spec, resolve_env

PathLike = str | os.PathLike
FILLS = ("error", "zero", "previous")
ISO_DATE = re.compile(r"^\d{4}-\d{2}-\d{2}$")
CALENDAR = ("calendar_cos", "calendar_sin")


@dataclass(frozen=True)
class HistoryConfig:
    """How to read a long-format demand history (the options of `cogol situations from-history`)."""

    date_column: str = "date"
    """Header name of the date column (ISO dates, YYYY-MM-DD)."""
    sku_column: str = "sku"
    """Header name of the SKU column."""
    quantity_column: str = "quantity"
    """Header name of the quantity column (units sold that day: demand, where no stock-out cut it short)."""
    stockout_column: str | None = None
    """Header name of a stock-out column (1/0, true/false, yes/no: the day sold out); None: none."""
    onhand_column: str | None = None
    """Header name of an on-hand column (units left at the end of the day, 0: it sold out); None: none."""
    cycle: int = 1
    """Length of the demand cycle for an env with cycle_length/cycle_position channels (7: the weekday)."""
    skus: tuple[str, ...] | None = None
    """SKUs to take, in channel order (SKU j is demand_j); None: every SKU of the file, sorted."""
    fill: str = "error"
    """A shared day without a row for a SKU: "error", "zero" (no sales) or "previous" (the day before's)."""
    outlier_factor: float = 50.0
    """A quantity above this many times the SKU's median daily quantity is refused (see `allow_outliers`)."""
    allow_outliers: bool = False
    """Keep quantities above the outlier bound."""
    length: int | None = None
    """Days per sequence; None: the env's episode length."""
    stride: int | None = None
    """Days between the starts of consecutive sequences; None: `length` (windows do not overlap)."""

    def __post_init__(self):
        for name in ("date_column", "sku_column", "quantity_column"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"{name} must be a non-empty column name, got {value!r}")
        columns = [self.date_column.strip(), self.sku_column.strip(), self.quantity_column.strip()]
        for name in ("stockout_column", "onhand_column"):
            value = getattr(self, name)
            if value is not None:
                if not isinstance(value, str) or not value.strip():
                    raise ValueError(f"{name} must be a non-empty column name or None, got {value!r}")
                columns.append(value.strip())
        if self.stockout_column is not None and self.onhand_column is not None:
            raise ValueError("give a stock-out column or an on-hand column, not both")
        if len(set(columns)) != len(columns):
            raise ValueError(f"the date, SKU, quantity (and stock-out or on-hand) columns must differ, got {columns}")
        if isinstance(self.cycle, bool) or not isinstance(self.cycle, int) or not 1 <= self.cycle <= 7:
            raise ValueError(f"cycle must be an integer 1..7 (days), got {self.cycle!r}")
        if self.skus is not None:
            skus = tuple(self.skus)
            if not skus or any(not isinstance(s, str) or not s.strip() for s in skus):
                raise ValueError(f"skus must be non-empty names, got {self.skus!r}")
            repeated = sorted({s for s in skus if skus.count(s) > 1})
            if repeated:
                raise ValueError(f"SKUs named more than once: {', '.join(repeated)}")
            object.__setattr__(self, "skus", tuple(s.strip() for s in skus))
        if self.fill not in FILLS:
            raise ValueError(f"fill must be one of {', '.join(FILLS)}, got {self.fill!r}")
        if not (isinstance(self.outlier_factor, (int, float)) and math.isfinite(self.outlier_factor)
                and self.outlier_factor > 1):
            raise ValueError(f"outlier_factor must be a finite number > 1, got {self.outlier_factor!r}")
        for name in ("length", "stride"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
                raise ValueError(f"{name} must be a positive integer (days) or None, got {value!r}")


@dataclass(frozen=True)
class History:
    """The result of `from_history`: the situation data and where its days came from."""

    data: SituationData
    """(M, T, k + 2): demand_0..demand_{k-1}, calendar_cos, calendar_sin; env set, z None."""
    skus: tuple[str, ...]
    """SKU of channel demand_j."""
    env_kwargs: dict
    """The env kwargs the data fits (num_skus = k)."""
    first_day: dt.date
    """First shared day (the first day of window 0)."""
    last_day: dt.date
    """Last shared day (may lie after the last window)."""
    window_starts: tuple[dt.date, ...]
    """First day of each sequence."""
    filled: dict[str, int] = field(default_factory=dict)
    """Days filled per SKU (fill "zero" or "previous")."""
    outliers_kept: int = 0
    """Quantities above the outlier bound kept because outliers were allowed."""
    censored: np.ndarray | None = None
    """(M, T, k) bool: the stock-out days of each window (their sales are a lower bound on demand); None when
    the file has no stock-out or on-hand column."""
    stockout_days: dict[str, int] = field(default_factory=dict)
    """Stock-out days per SKU over the shared span."""
    warnings: tuple[str, ...] = ()
    """What the conversion could not do exactly (censored sales it cannot mark, a file that cannot tell)."""

    @property
    def days(self) -> int:
        return (self.last_day - self.first_day).days + 1


def calendar_channels(dates) -> np.ndarray:
    """(D,) dates -> (D, 2) (cos, sin) of 2 pi (day_of_year - 1) / days_in_that_year (see the module doc)."""
    out = np.empty((len(dates), 2))
    for i, d in enumerate(dates):
        year_start = dt.date(d.year, 1, 1)
        angle = 2 * math.pi * (d - year_start).days / (dt.date(d.year + 1, 1, 1) - year_start).days
        out[i] = math.cos(angle), math.sin(angle)
    return out


@dataclass
class _Row:
    line: int
    date: dt.date
    sku: str
    quantity: float
    cell: str
    stockout: bool | None = None


def _column(cols: list[str], name: str, flag: str, path: PathLike) -> int:
    matches = [j for j, c in enumerate(cols) if c == name]
    if not matches:
        raise SituationDataError(f"no column {name!r} in the header (columns: {', '.join(cols)}); give the "
                                 f"name this file uses ({flag})", path, 1)
    if len(matches) > 1:
        raise SituationDataError(f"column {name!r} appears {len(matches)} times in the header", path, 1)
    return matches[0]


def _parse_rows(path: PathLike, cfg: HistoryConfig) -> list[_Row]:
    header, records = _csv_rows(path)
    cols = [c.strip() for c in header]
    jd = _column(cols, cfg.date_column.strip(), "--date-column", path)
    js = _column(cols, cfg.sku_column.strip(), "--sku-column", path)
    jq = _column(cols, cfg.quantity_column.strip(), "--quantity-column", path)
    jf = None if cfg.stockout_column is None else _column(cols, cfg.stockout_column.strip(), "--stockout-column", path)
    jo = None if cfg.onhand_column is None else _column(cols, cfg.onhand_column.strip(), "--onhand-column", path)
    if not records:
        raise SituationDataError("no data rows after the header", path, 2)
    rows = []
    for line, cells in records:
        if len(cells) != len(cols):
            raise SituationDataError(f"{len(cells)} cells, the header has {len(cols)} columns", path, line)
        date_cell, sku, q_cell = cells[jd].strip(), cells[js].strip(), cells[jq].strip()
        try:
            if not ISO_DATE.match(date_cell):
                raise ValueError
            date = dt.date.fromisoformat(date_cell)
        except ValueError:
            raise SituationDataError(f"unparseable date {cells[jd]!r} in column {cols[jd]!r}: expected an ISO "
                                     "date YYYY-MM-DD", path, line) from None
        if not sku:
            raise SituationDataError(f"empty SKU in column {cols[js]!r}", path, line)
        try:
            quantity = float(q_cell)
        except ValueError:
            raise SituationDataError(f"non-numeric quantity {cells[jq]!r} in column {cols[jq]!r}", path, line) from None
        rows.append(_Row(line, date, sku, quantity, q_cell, _stockout(cells, jf, jo, cols, path, line)))
    return rows


FLAGS = {"1": True, "true": True, "yes": True, "y": True, "t": True,
         "0": False, "false": False, "no": False, "n": False, "f": False}


def _stockout(cells: list[str], jf: int | None, jo: int | None, cols: list[str], path: PathLike,
              line: int) -> bool | None:
    """The row's stock-out flag from a stock-out or an on-hand column (None without either)."""
    if jf is not None:
        cell = cells[jf].strip().lower()
        if cell not in FLAGS:
            raise SituationDataError(f"stock-out flag {cells[jf]!r} in column {cols[jf]!r}: expected 1/0, true/false "
                                     "or yes/no", path, line)
        return FLAGS[cell]
    if jo is not None:
        try:
            onhand = float(cells[jo].strip())
        except ValueError:
            raise SituationDataError(f"non-numeric on-hand {cells[jo]!r} in column {cols[jo]!r}", path, line) from None
        if not math.isfinite(onhand) or onhand < 0:
            raise SituationDataError(f"on-hand {cells[jo].strip()} in column {cols[jo]!r} must be a number >= 0 "
                                     "(units left at the end of the day)", path, line)
        return onhand == 0
    return None


def _select(rows: list[_Row], cfg: HistoryConfig, path: PathLike) -> tuple[str, ...]:
    present = sorted({r.sku for r in rows})
    if cfg.skus is None:
        return tuple(present)
    unknown = [s for s in cfg.skus if s not in present]
    if unknown:
        shown = ", ".join(present[:20]) + (f", ... ({len(present)} SKUs)" if len(present) > 20 else "")
        raise SituationDataError(f"no rows for SKU {', '.join(map(repr, unknown))}; the file has {shown}", path)
    return cfg.skus


SINGLE_ITEM_ENVS = ("lost_sales",)
"""Envs of one item (no num_skus): a history for them has one SKU."""


def _env(env: str, env_kwargs: dict, skus: tuple[str, ...], path: PathLike):
    """(env, its spec, its kwargs) of a history of `skus` (the old spelling resolved: `envs.resolve_env`)."""
    env, env_kwargs = resolve_env(env, env_kwargs)
    k = len(skus)
    if env in SINGLE_ITEM_ENVS:
        if k != 1:
            raise SituationDataError(f"{k} SKUs selected ({', '.join(skus)}) but env {env} has one "
                                     "item: select one SKU (--sku)", path)
        spec = get_spec(env, **env_kwargs)
        _channels_fillable(spec, k, env)
        return env, spec, dict(env_kwargs)
    if "num_skus" in env_kwargs and env_kwargs["num_skus"] != k:
        raise SituationDataError(f"{k} SKUs selected ({', '.join(skus)}) but the env kwargs say num_skus="
                                 f"{env_kwargs['num_skus']}: select {env_kwargs['num_skus']} SKUs (--sku) or "
                                 f"set num_skus={k}", path)
    kwargs = {**env_kwargs, "num_skus": k}
    spec = get_spec(env, **kwargs)
    _channels_fillable(spec, k, env)
    return env, spec, kwargs


def _fillable(k: int) -> tuple[str, ...]:
    single = ("demand", "sales", "stockout") if k == 1 else ()
    return tuple(f"demand_{j}" for j in range(k)) + CALENDAR + single + ("cycle_length", "cycle_position")


def _channels_fillable(spec, k: int, env: str) -> None:
    missing = [n for n in spec.situation_names if n not in _fillable(k)]
    if missing:
        raise ValueError(f"env {env!r} has situation channels {', '.join(spec.situation_names)}; a demand "
                         f"history of {k} SKU(s) fills {', '.join(_fillable(k))}, not {', '.join(missing)}")


def _by_sku(rows: list[_Row], skus: tuple[str, ...], path: PathLike) -> dict[str, dict[dt.date, _Row]]:
    """Rows of the selected SKUs by date; value checks in file order."""
    table: dict[str, dict[dt.date, _Row]] = {s: {} for s in skus}
    for r in rows:
        days = table.get(r.sku)
        if days is None:
            continue
        if not math.isfinite(r.quantity):
            raise SituationDataError(f"SKU {r.sku!r} on {r.date}: quantity {r.cell!r} is not finite", path, r.line)
        if r.quantity < 0:
            raise SituationDataError(f"SKU {r.sku!r} on {r.date}: quantity {r.cell} is negative: demand counts "
                                     "units demanded, >= 0 (take returns out of the export first)", path, r.line)
        if r.date in days:
            raise SituationDataError(f"a second row for SKU {r.sku!r} on {r.date} (the first is line "
                                     f"{days[r.date].line}): one row per (date, SKU)", path, r.line)
        days[r.date] = r
    return table


def _shared_span(table: dict[str, dict[dt.date, _Row]], length: int, path: PathLike) -> tuple[dt.date, dt.date]:
    first = {s: min(days) for s, days in table.items()}
    last = {s: max(days) for s, days in table.items()}
    late = max(first, key=lambda s: (first[s], s))
    early = min(last, key=lambda s: (last[s], s))
    start, end = first[late], last[early]
    if start > end:
        raise SituationDataError(f"SKU {late!r} starts on {start} (this line), after SKU {early!r} ends on {end} "
                                 f"(line {table[early][end].line}): the selected SKUs share no dates", path,
                                 table[late][start].line)
    days = (end - start).days + 1
    if days < length:
        raise SituationDataError(f"the selected SKUs share {days} days, {start}..{end} (from SKU {late!r} on line "
                                 f"{table[late][start].line} to SKU {early!r} on this line): fewer than one window "
                                 f"of {length} days", path, table[early][end].line)
    return start, end


def _daily(table: dict[str, dict[dt.date, _Row]], skus: tuple[str, ...], start: dt.date, days: int, fill: str,
           path: PathLike):
    """(D, k) quantities over the shared span, lines (D, k) (0 where filled), the filled counts and the stock-out
    flags (D, k) (a filled day: none with fill "zero", the day before's with "previous")."""
    q = np.zeros((days, len(skus)))
    flags = np.zeros((days, len(skus)), dtype=bool)
    lines = np.zeros((days, len(skus)), dtype=np.int64)
    missing = {s: [] for s in skus}
    for j, s in enumerate(skus):
        for i in range(days):
            r = table[s].get(start + dt.timedelta(days=i))
            if r is None:
                missing[s].append(i)
                q[i, j] = 0.0 if fill == "zero" else q[i - 1, j]  # i > 0: the span starts on a row of every SKU
                flags[i, j] = False if fill == "zero" else flags[i - 1, j]
            else:
                q[i, j], lines[i, j], flags[i, j] = r.quantity, r.line, bool(r.stockout)
    total = sum(len(v) for v in missing.values())
    if total and fill == "error":
        i, s = min((v[0], s) for s, v in missing.items() if v)
        day = start + dt.timedelta(days=i)
        before = max(d for d in table[s] if d < day)  # the span starts on a row of every SKU
        after = min(d for d in table[s] if d > day)  # and every SKU has rows up to its end or later
        raise SituationDataError(
            f"SKU {s!r} has no row for {day}: its rows jump from {before} (this line) to {after} (line "
            f"{table[s][after].line}); {total} day(s) of the shared span {start}.."
            f"{start + dt.timedelta(days=days - 1)} are missing over all SKUs: fill them (--fill zero or "
            "--fill previous) or fix the file", path, table[s][before].line)
    return q, lines, {s: len(v) for s, v in missing.items() if v}, flags


def _outliers(q: np.ndarray, lines: np.ndarray, skus: tuple[str, ...], cfg: HistoryConfig, path: PathLike,
              start: dt.date) -> int:
    """Count (and unless allowed refuse) quantities above outlier_factor x the SKU's median positive quantity."""
    hits = []
    for j, s in enumerate(skus):
        given = q[lines[:, j] > 0, j]
        positive = given[given > 0]
        if positive.size == 0:
            continue
        median = float(np.median(positive))
        bound = cfg.outlier_factor * median
        for i in np.flatnonzero((q[:, j] > bound) & (lines[:, j] > 0)):
            hits.append((int(lines[i, j]), s, start + dt.timedelta(days=int(i)), float(q[i, j]), median, bound))
    if hits and not cfg.allow_outliers:
        line, s, day, value, median, bound = min(hits)
        raise SituationDataError(
            f"SKU {s!r} on {day}: quantity {value:g} is above the outlier bound {bound:g} = {cfg.outlier_factor:g} "
            f"x its median daily quantity {median:g} (over its days with demand); {len(hits)} such row(s) in all: "
            "fix them, or keep them (--allow-outliers)", path, line)
    return len(hits)


def from_history(path: PathLike, env: str = "inventory", env_kwargs: dict | None = None,
                 config: HistoryConfig | None = None) -> History:
    """Read a long-format demand history and cut it into situation sequences of `env` (see the module doc)."""
    cfg = config or HistoryConfig()
    rows = _parse_rows(path, cfg)
    skus = _select(rows, cfg, path)
    env, spec, kwargs = _env(env, dict(env_kwargs or {}), skus, path)
    length = cfg.length or spec.episode_length
    stride = cfg.stride or length
    table = _by_sku(rows, skus, path)
    start, end = _shared_span(table, length, path)
    days = (end - start).days + 1
    q, lines, filled, flags = _daily(table, skus, start, days, cfg.fill, path)
    kept = _outliers(q, lines, skus, cfg, path, start)
    dates = [start + dt.timedelta(days=i) for i in range(days)]
    channels = _channel_values(q, flags, dates, cfg.cycle)
    daily = np.column_stack([channels[n] for n in spec.situation_names])
    starts = list(range(0, days - length + 1, stride))
    data = SituationData(np.stack([daily[i:i + length] for i in starts]), spec.situation_names, None, env)
    told = cfg.stockout_column is not None or cfg.onhand_column is not None
    censored = np.stack([flags[i:i + length] for i in starts]) if told else None
    outs = {s: int(flags[:, j].sum()) for j, s in enumerate(skus)} if told else {}
    return History(data, skus, kwargs, start, end, tuple(dates[i] for i in starts), filled, kept, censored, outs,
                   _warnings(path, spec.situation_names, told, sum(outs.values())))


def _channel_values(q: np.ndarray, flags: np.ndarray, dates, cycle: int) -> dict[str, np.ndarray]:
    """Every channel a history can fill, per day."""
    cal = calendar_channels(dates)
    out = {f"demand_{j}": q[:, j] for j in range(q.shape[1])}
    out.update(calendar_cos=cal[:, 0], calendar_sin=cal[:, 1], cycle_length=np.full(len(dates), float(cycle)),
               cycle_position=np.array([(d.toordinal() - 1) % cycle for d in dates], dtype=np.float64))
    if q.shape[1] == 1:
        out.update(demand=q[:, 0], sales=q[:, 0], stockout=flags[:, 0].astype(np.float64))
    return out


def _warnings(path: PathLike, names: tuple[str, ...], told: bool, stockouts: int) -> tuple[str, ...]:
    if not told:
        return (f"{path}: no stock-out or on-hand column (--stockout-column, --onhand-column): on a day that "
                "sold out its quantity is the sales, a lower bound on demand, and nothing marks such days",)
    if stockouts and "stockout" not in names:
        return (f"{path}: {stockouts} stock-out day(s): this env's demand channels carry their sales, lower bounds "
                "on demand (an env with the censored observation keeps them apart: --env lost_sales)",)
    return ()


@dataclass(frozen=True)
class DailyHistory:
    """A long-format history as daily series over the SKUs' shared span (what a replay plant needs, uncut)."""

    skus: tuple[str, ...]
    dates: tuple[dt.date, ...]
    quantity: np.ndarray
    """(D, k) units sold per day (demand where the day did not sell out)."""
    stockout: np.ndarray | None
    """(D, k) whether the day sold out (its quantity a lower bound on demand); None without such a column."""
    filled: dict[str, int]
    outliers_kept: int


def daily_history(path: PathLike, config: HistoryConfig | None = None, min_days: int = 2) -> DailyHistory:
    """Read a long-format history (the columns, checks and options of `from_history`) as daily series."""
    cfg = config or HistoryConfig()
    rows = _parse_rows(path, cfg)
    skus = _select(rows, cfg, path)
    table = _by_sku(rows, skus, path)
    start, end = _shared_span(table, cfg.length or min_days, path)
    days = (end - start).days + 1
    q, lines, filled, flags = _daily(table, skus, start, days, cfg.fill, path)
    kept = _outliers(q, lines, skus, cfg, path, start)
    told = cfg.stockout_column is not None or cfg.onhand_column is not None
    dates = tuple(start + dt.timedelta(days=i) for i in range(days))
    return DailyHistory(skus, dates, q, flags if told else None, filled, kept)
