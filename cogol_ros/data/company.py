"""A company's demand history: many warehouses, many SKUs, one long-format file (docs/fleet.md).

Input: a CSV with a header and one row per (date, warehouse, SKU): a date column (ISO dates, YYYY-MM-DD), a
warehouse column, a SKU column and a quantity column (units sold that day), optionally a stock-out or an on-hand
column; the names are configurable, other columns are ignored, rows may come in any order. Every (warehouse, SKU)
pair is its own series; the names are kept, the series sorted by (warehouse, SKU): series j is column j of the
arrays of `CompanyHistory`.

The values are checked as `data.history` checks a one-warehouse file (its parsing of a cell, its flags, its
outlier rule, its fill), per series instead of over the shared span:

* Days: the union of the series' spans, daily. A series is active from its own first date to its own last
  (`active`): one that starts later joined (a new SKU), one that ends earlier left (a delisted SKU). A day inside
  a series' span without a row is an error of that series, unless `fill` is "zero" or "previous".
* What refuses the whole file (`SituationDataError`, "FILE: line N: ..."): a header without the named columns, a
  row with more cells than the header, a blank line inside the data, an empty warehouse or SKU cell (a row that
  belongs to no series; a row with fewer cells than the header reads as empty cells).
* What excludes one series, reported with its line (`problems`): an unparseable date, a quantity that is not a
  finite number >= 0, a bad stock-out flag or on-hand, a second row for a (date, series), a missing day (fill
  "error"), a quantity above `outlier_factor` x the series' median positive quantity (unless `allow_outliers`).
  An excluded series keeps its name and slot but is never active: no series is lost to another one's bad row,
  and the excluded one is held on a safe order (nothing ordered, `inventory.fleet`) and listed in every report.
  `strict=True` refuses the file at the problem of the lowest line instead (what `data.history` does).

Reading is chunked (`chunk_rows` rows of `pandas.read_csv` at a time, strings only within a chunk): each chunk's
dates, names, quantities and flags are factorised, their few distinct values parsed once, and the rows scattered
into (days, series) numpy arrays, so a file of 100,000 series is never a list of Python rows.
"""
from __future__ import annotations

import csv
import datetime as dt
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cogol_ros.data.history import FLAGS, ISO_DATE, HistoryConfig, _column
from cogol_ros.data.situations import SituationData, SituationDataError

PathLike = str | os.PathLike


@dataclass(frozen=True)
class CompanyConfig:
    """How to read a company's history (the options of `cogol backtest --warehouse-column`)."""

    date_column: str = "date"
    """Header name of the date column (ISO dates, YYYY-MM-DD)."""
    warehouse_column: str = "warehouse"
    """Header name of the warehouse column."""
    sku_column: str = "sku"
    """Header name of the SKU column."""
    quantity_column: str = "quantity"
    """Header name of the quantity column (units sold that day)."""
    stockout_column: str | None = None
    """Header name of a stock-out column (1/0, true/false, yes/no); None: none."""
    onhand_column: str | None = None
    """Header name of an on-hand column (units left at the end of the day, 0: sold out); None: none."""
    fill: str = "error"
    """A day inside a series' span without a row: "error" (the series is excluded), "zero" or "previous"."""
    outlier_factor: float = 50.0
    """A quantity above this many times the series' median positive quantity is a problem of the series."""
    allow_outliers: bool = False
    """Keep quantities above the outlier bound."""
    strict: bool = False
    """Refuse the file at its first problem (lowest line) instead of excluding the series."""
    chunk_rows: int = 1_000_000
    """Rows read per chunk."""
    max_days: int = 3660
    """The longest span of dates a file may have (a year mistyped would otherwise make a grid of centuries)."""

    def __post_init__(self):
        HistoryConfig(date_column=self.date_column, sku_column=self.sku_column, quantity_column=self.quantity_column,
                      stockout_column=self.stockout_column, onhand_column=self.onhand_column, fill=self.fill,
                      outlier_factor=self.outlier_factor, allow_outliers=self.allow_outliers)
        w = self.warehouse_column
        if not isinstance(w, str) or not w.strip():
            raise ValueError(f"warehouse_column must be a non-empty column name, got {w!r}")
        others = [c.strip() for c in (self.date_column, self.sku_column, self.quantity_column, self.stockout_column,
                                      self.onhand_column) if c is not None]
        if w.strip() in others:
            raise ValueError(f"the warehouse column {w!r} must differ from the date, SKU, quantity and flag columns")
        for name in ("chunk_rows", "max_days"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")

    @property
    def told(self) -> bool:
        """The file marks sold-out days (a stock-out or an on-hand column)."""
        return self.stockout_column is not None or self.onhand_column is not None


@dataclass(frozen=True)
class CompanyHistory:
    """Daily series of every (warehouse, SKU) of a company over the union of their spans."""

    series: tuple[tuple[str, str], ...]
    """(warehouse, SKU) of column j, sorted."""
    dates: tuple[dt.date, ...]
    """The days of the rows (D,): the union of the series' spans."""
    quantity: np.ndarray
    """(D, N) float64 units sold; 0 where the series is not active."""
    stockout: np.ndarray | None
    """(D, N) bool: the day sold out (its quantity a lower bound on demand); None without such a column."""
    active: np.ndarray
    """(D, N) bool: the day is inside the series' own first..last date (never for an excluded series)."""
    problems: dict[tuple[str, str], str] = field(default_factory=dict)
    """Excluded series -> why ("FILE: line N: ..."), in series order."""
    filled: dict[tuple[str, str], int] = field(default_factory=dict)
    """Days filled per series (fill "zero" or "previous")."""
    outliers_kept: int = 0
    """Quantities above the outlier bound kept because outliers were allowed."""
    warnings: tuple[str, ...] = ()
    index: np.ndarray | None = None
    """(N,) the series' positions in the company they were taken from (`subset`); None: 0..N-1."""

    def __post_init__(self):
        d, n = len(self.dates), len(self.series)
        for name in ("quantity", "active") + (() if self.stockout is None else ("stockout",)):
            if np.shape(getattr(self, name)) != (d, n):
                raise ValueError(f"CompanyHistory.{name} must be (days, series) = ({d}, {n}), "
                                 f"got {np.shape(getattr(self, name))}")
        if self.index is None:
            object.__setattr__(self, "index", np.arange(n))

    @property
    def num_series(self) -> int:
        return len(self.series)

    @property
    def days(self) -> int:
        return len(self.dates)

    @property
    def warehouses(self) -> tuple[str, ...]:
        """The warehouses, sorted."""
        return tuple(sorted({w for w, _ in self.series}))

    @property
    def warehouse_of(self) -> np.ndarray:
        """(N,) index into `warehouses` of each series."""
        pos = {w: i for i, w in enumerate(self.warehouses)}
        return np.array([pos[w] for w, _ in self.series], dtype=np.int64)

    @property
    def keys(self) -> tuple[str, ...]:
        """"warehouse/SKU" of each series (how reports and topics name it)."""
        return tuple(f"{w}/{s}" for w, s in self.series)

    @property
    def excluded(self) -> np.ndarray:
        """(N,) bool: the series has a problem and is never active."""
        return np.array([s in self.problems for s in self.series], dtype=bool)

    @property
    def first_day(self) -> np.ndarray:
        """(N,) index of each series' first active day; -1 for an excluded series."""
        any_ = self.active.any(0)
        return np.where(any_, self.active.argmax(0), -1)

    @property
    def last_day(self) -> np.ndarray:
        """(N,) index of each series' last active day; -1 for an excluded series."""
        any_ = self.active.any(0)
        return np.where(any_, self.days - 1 - self.active[::-1].argmax(0), -1)

    def subset(self, idx) -> "CompanyHistory":
        """The series `idx` (indices into this history), with the same days; `index` keeps their positions."""
        idx = np.asarray(idx, dtype=np.int64)
        series = tuple(self.series[i] for i in idx)
        keep = set(series)
        return replace(self, series=series, quantity=self.quantity[:, idx], active=self.active[:, idx],
                       stockout=None if self.stockout is None else self.stockout[:, idx],
                       problems={k: v for k, v in self.problems.items() if k in keep},
                       filled={k: v for k, v in self.filled.items() if k in keep}, index=self.index[idx])


# -- reading -----------------------------------------------------------------------------------------------------

def _header(path: PathLike) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            first = f.readline()
    except UnicodeDecodeError as e:
        raise SituationDataError(f"not UTF-8 text ({e.reason})", path, 1) from None
    if not first.strip():
        raise SituationDataError("empty file: expected a header line", path, 1)
    return next(csv.reader([first]))


_ORDINAL_EPOCH = dt.date(1970, 1, 1).toordinal()


def _parse_date(cell: str) -> int:
    """Days since 1970-01-01 of an ISO date cell, or a very negative number where it does not parse (the rule of
    `data.history`)."""
    c = cell.strip()
    try:
        if not ISO_DATE.match(c):
            raise ValueError
        return dt.date.fromisoformat(c).toordinal() - _ORDINAL_EPOCH
    except ValueError:
        return _NO_DATE


_NO_DATE = -(2 ** 40)


def _parse_quantity(cell: str) -> float | None:
    try:
        return float(cell.strip())
    except ValueError:
        return None


class _Problems:
    """The first problem (lowest line) of each series, by its discovery id."""

    def __init__(self):
        self.first: dict[int, tuple[int, str]] = {}

    def add(self, sid: int, line: int, message: str) -> None:
        old = self.first.get(sid)
        if old is None or line < old[0]:
            self.first[sid] = (int(line), message)

    def add_rows(self, sids: np.ndarray, lines: np.ndarray, message_of) -> None:
        """Rows (in line order) with a problem: the first of each series gets `message_of(row)`."""
        if sids.size == 0:
            return
        uniq, first = np.unique(sids, return_index=True)
        for s, i in zip(uniq.tolist(), first.tolist()):
            old = self.first.get(s)
            if old is None or lines[i] < old[0]:
                self.first[s] = (int(lines[i]), message_of(i))


class _Grid:
    """(days, series) arrays that grow as chunks bring new days and series: quantity, the line of the row that set a
    cell (0: none) and the stock-out flag."""

    def __init__(self):
        self.origin = None  # day number of row 0
        self.q = np.zeros((0, 0))
        self.line = np.zeros((0, 0), dtype=np.int32)
        self.flag = np.zeros((0, 0), dtype=bool)

    def fit(self, lo: int, hi: int, n: int) -> None:
        """Make room for days lo..hi and n series (growing with slack, as a list does)."""
        d0, n0 = self.q.shape
        if self.origin is not None and lo >= self.origin and hi < self.origin + d0 and n <= n0:
            return
        if self.origin is None:
            start, end = lo, hi
        else:
            start, end = min(lo, self.origin), max(hi, self.origin + d0 - 1)
            start -= min(d0, 366) if start < self.origin else 0
            end += min(d0, 366) if end > self.origin + d0 - 1 else 0
        new_d, new_n = end - start + 1, (n0 if n <= n0 else max(n, 2 * n0, 16))
        q = np.zeros((new_d, new_n))
        line = np.zeros((new_d, new_n), dtype=np.int32)
        flag = np.zeros((new_d, new_n), dtype=bool)
        if self.origin is not None:
            off = self.origin - start
            q[off:off + d0, :n0], line[off:off + d0, :n0], flag[off:off + d0, :n0] = self.q, self.line, self.flag
        self.q, self.line, self.flag, self.origin = q, line, flag, start


def company_history(path: PathLike, config: CompanyConfig | None = None) -> CompanyHistory:
    """Read a company's long-format history (see the module doc)."""
    import pandas as pd

    cfg = config or CompanyConfig()
    header = _header(path)
    cols = [c.strip() for c in header]
    used = {"date": _column(cols, cfg.date_column.strip(), "--date-column", path),
            "warehouse": _column(cols, cfg.warehouse_column.strip(), "--warehouse-column", path),
            "sku": _column(cols, cfg.sku_column.strip(), "--sku-column", path),
            "quantity": _column(cols, cfg.quantity_column.strip(), "--quantity-column", path)}
    if cfg.stockout_column is not None:
        used["stockout"] = _column(cols, cfg.stockout_column.strip(), "--stockout-column", path)
    if cfg.onhand_column is not None:
        used["onhand"] = _column(cols, cfg.onhand_column.strip(), "--onhand-column", path)

    names: dict[tuple[str, str], int] = {}   # (warehouse, SKU) -> discovery id
    pair_id: dict[int, int] = {}             # warehouse code << 32 | SKU code -> discovery id
    wh_code: dict[str, int] = {}
    sku_code: dict[str, int] = {}
    date_cache: dict[str, int] = {}
    problems = _Problems()
    grid = _Grid()
    blank_at = None  # line of a blank line seen (an error if data follows)
    rows_read = 0
    try:
        # every column is read: pandas checks a row's cell count only then
        reader = pd.read_csv(path, dtype=str, keep_default_na=False, na_filter=False,
                             skip_blank_lines=False, chunksize=cfg.chunk_rows, encoding="utf-8-sig", header=0,
                             engine="c")
        for chunk in reader:
            n = len(chunk)
            if n == 0:
                continue
            lines = np.arange(rows_read + 2, rows_read + 2 + n, dtype=np.int64)
            rows_read += n
            arr = [chunk.iloc[:, used[k]].to_numpy(dtype=object) for k in ("date", "warehouse", "sku", "quantity")]
            flag_cells = None
            for k in ("stockout", "onhand"):
                if k in used:
                    flag_cells = chunk.iloc[:, used[k]].to_numpy(dtype=object)
            # blank lines: every cell empty (the used ones first, the rest only where those are)
            empty = np.ones(n, dtype=bool)
            for a in arr + ([] if flag_cells is None else [flag_cells]):
                empty &= a == ""
            if empty.any():
                rest = chunk.iloc[np.flatnonzero(empty)].to_numpy(dtype=object)
                empty[np.flatnonzero(empty)] = (rest == "").all(1)
            if blank_at is not None and not empty.all():
                raise SituationDataError("blank line inside the data", path, blank_at)
            if empty.any():
                first_blank = int(np.argmax(empty))
                if not empty[first_blank:].all():
                    raise SituationDataError("blank line inside the data", path, int(lines[first_blank]))
                blank_at = int(lines[first_blank])
                keep = ~empty
                arr = [a[keep] for a in arr]
                flag_cells = None if flag_cells is None else flag_cells[keep]
                lines = lines[keep]
                n = len(lines)
                if n == 0:
                    continue
            sid = _series_ids(arr[1], arr[2], lines, cols, used, wh_code, sku_code, pair_id, names, path)
            day = _dates(arr[0], date_cache)
            q, qbad = _quantities(arr[3])
            flag, fbad = _flags(flag_cells, cfg, n)
            bad = _row_problems(problems, sid, lines, day, q, qbad, fbad, arr, flag_cells, cols, used, names)
            good = ~bad
            if good.any():
                _span(grid, day[good], lines[good], cfg.max_days, path)
                _scatter(grid, problems, sid[good], day[good], q[good], flag[good], lines[good], len(names), names)
    except SituationDataError:
        raise
    except UnicodeDecodeError as e:
        raise SituationDataError(f"not UTF-8 text ({e.reason})", path) from None
    except pd.errors.ParserError as e:
        raise SituationDataError(_parser_message(e, len(cols)), path, _parser_line(e)) from None
    if not names:
        raise SituationDataError("no data rows after the header", path, 2)
    return _finish(path, cfg, grid, names, problems)


def _parser_line(e: Exception) -> int | None:
    import re

    m = re.search(r"line (\d+)", str(e))
    return int(m.group(1)) if m else None


def _parser_message(e: Exception, ncols: int) -> str:
    import re

    m = re.search(r"saw (\d+)", str(e))
    if m:
        return f"{m.group(1)} cells, the header has {ncols} columns"
    return f"unreadable CSV ({e})"


def _series_ids(wh: np.ndarray, sku: np.ndarray, lines, cols, used, wh_code, sku_code, pair_id, names, path):
    """Discovery ids of the rows' (warehouse, SKU); an empty name refuses the file."""
    import pandas as pd

    codes = []
    for cells, table, key in ((wh, wh_code, "warehouse"), (sku, sku_code, "sku")):
        local, uniq = pd.factorize(cells)
        mapped = np.empty(len(uniq), dtype=np.int64)
        for i, u in enumerate(uniq):
            name = u.strip()
            if not name:
                row = int(np.argmax(local == i))
                what = "warehouse" if key == "warehouse" else "SKU"
                raise SituationDataError(f"empty {what} in column {cols[used[key]]!r} (or a row with fewer cells "
                                         "than the header)", path, int(lines[row]))
            mapped[i] = table.setdefault(name, len(table))
        codes.append(mapped[local])
    pair = (codes[0] << 32) | codes[1]
    local, uniq = pd.factorize(pair)
    mapped = np.empty(len(uniq), dtype=np.int64)
    inv_w = inv_s = None
    for i, p in enumerate(uniq.tolist()):
        got = pair_id.get(p)
        if got is None:
            if inv_w is None:
                inv_w = {v: k for k, v in wh_code.items()}
                inv_s = {v: k for k, v in sku_code.items()}
            got = len(names)
            names[(inv_w[p >> 32], inv_s[p & 0xFFFFFFFF])] = got
            pair_id[p] = got
        mapped[i] = got
    return mapped[local]


def _dates(cells: np.ndarray, cache: dict[str, int]) -> np.ndarray:
    import pandas as pd

    local, uniq = pd.factorize(cells)
    mapped = np.empty(len(uniq), dtype=np.int64)
    for i, u in enumerate(uniq):
        v = cache.get(u)
        if v is None:
            v = cache[u] = _parse_date(u)
        mapped[i] = v
    return mapped[local]


def _quantities(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Floats of the cells (as `float(cell.strip())`) and where they do not parse."""
    import pandas as pd

    local, uniq = pd.factorize(cells)
    mapped = np.empty(len(uniq))
    bad = np.zeros(len(uniq), dtype=bool)
    for i, u in enumerate(uniq):
        v = _parse_quantity(u)
        if v is None:
            bad[i], v = True, 0.0
        mapped[i] = v
    return mapped[local], bad[local]


def _flags(cells: np.ndarray | None, cfg: CompanyConfig, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Stock-out flags from a stock-out or an on-hand column, and which cells are bad (the rule of data.history)."""
    import pandas as pd

    if cells is None:
        return np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
    local, uniq = pd.factorize(cells)
    flag = np.zeros(len(uniq), dtype=bool)
    bad = np.zeros(len(uniq), dtype=bool)
    for i, u in enumerate(uniq):
        if cfg.stockout_column is not None:
            c = u.strip().lower()
            if c in FLAGS:
                flag[i] = FLAGS[c]
            else:
                bad[i] = True
        else:
            v = _parse_quantity(u)
            if v is None or not math.isfinite(v) or v < 0:
                bad[i] = True
            else:
                flag[i] = v == 0
    return flag[local], bad[local]


def _row_problems(problems: _Problems, sid, lines, day, q, qbad, fbad, arr, flag_cells, cols, used,
                  names) -> np.ndarray:
    """Mark the rows whose values are bad; the first of each series is its problem. Returns the bad rows."""
    label = None

    def who(i):
        nonlocal label
        if label is None:
            label = {v: k for k, v in names.items()}
        w, s = label[int(sid[i])]
        return f"SKU {s!r} of warehouse {w!r}"

    dc, qc = cols[used["date"]], cols[used["quantity"]]
    checks = [
        (day == _NO_DATE, lambda i: f"unparseable date {arr[0][i]!r} in column {dc!r}: expected an ISO date "
                                    "YYYY-MM-DD"),
        (qbad, lambda i: f"non-numeric quantity {arr[3][i]!r} in column {qc!r}" + (
            " (or a row with fewer cells than the header)" if arr[3][i] == "" else "")),
        (~qbad & ~np.isfinite(q), lambda i: f"{who(i)}: quantity {arr[3][i].strip()!r} is not finite"),
        (~qbad & (q < 0), lambda i: f"{who(i)}: quantity {arr[3][i].strip()} is negative: demand counts units "
                                    "demanded, >= 0 (take returns out of the export first)"),
    ]
    if flag_cells is not None:
        if "stockout" in used:
            fc = cols[used["stockout"]]
            checks.append((fbad, lambda i: f"stock-out flag {flag_cells[i]!r} in column {fc!r}: expected 1/0, "
                                           "true/false or yes/no"))
        else:
            oc = cols[used["onhand"]]
            checks.append((fbad, lambda i: f"on-hand {flag_cells[i].strip()!r} in column {oc!r} must be a number "
                                           ">= 0 (units left at the end of the day)"))
    bad = np.zeros(len(sid), dtype=bool)
    for mask, message in checks:
        rows = np.flatnonzero(mask & ~bad)
        if rows.size:
            problems.add_rows(sid[rows], lines[rows], lambda k, rows=rows, message=message: message(rows[k]))
            bad |= mask
    return bad


def _span(grid: _Grid, day: np.ndarray, lines: np.ndarray, max_days: int, path) -> None:
    """Refuse a file whose dates span more than max_days (the chunk's extreme rows and the grid's)."""
    lo, hi = int(day.min()), int(day.max())
    if grid.origin is not None:
        given = np.flatnonzero(grid.line.any(1))
        if given.size:
            lo, hi = min(lo, grid.origin + int(given[0])), max(hi, grid.origin + int(given[-1]))
    if hi - lo + 1 > max_days:
        worst = int(np.argmin(day)) if day.min() == lo else int(np.argmax(day))
        first = dt.date.fromordinal(lo + _ORDINAL_EPOCH)
        last = dt.date.fromordinal(hi + _ORDINAL_EPOCH)
        raise SituationDataError(f"the dates span {first}..{last}, {hi - lo + 1} days, more than {max_days} "
                                 "(a mistyped year?): fix the date or raise max_days", path, int(lines[worst]))


def _scatter(grid: _Grid, problems: _Problems, sid, day, q, flag, lines, n_series, names) -> None:
    """Rows into the grid; a second row for a (date, series) is that series' problem."""
    grid.fit(int(day.min()), int(day.max()), n_series)
    row = day - grid.origin
    cell = row * grid.q.shape[1] + sid
    order = np.argsort(cell, kind="stable")  # rows of one cell stay in line order
    sorted_cells = cell[order]
    repeat = np.zeros(len(cell), dtype=bool)
    repeat[order[1:]] = sorted_cells[1:] == sorted_cells[:-1]
    earlier = grid.line.ravel()[cell]
    label = {v: k for k, v in names.items()} if (repeat.any() or (earlier > 0).any()) else None
    for i in np.flatnonzero(repeat | (earlier > 0)):
        if earlier[i] > 0:
            first = int(earlier[i])
        else:
            pos = np.searchsorted(sorted_cells, cell[i])
            first = int(lines[order[pos]])
        w, s = label[int(sid[i])]
        date = dt.date.fromordinal(int(day[i]) + _ORDINAL_EPOCH)
        problems.add(int(sid[i]), int(lines[i]), f"a second row for SKU {s!r} of warehouse {w!r} on {date} (the "
                                                 f"first is line {first}): one row per (date, warehouse, SKU)")
    ok = ~repeat & (earlier == 0)
    grid.q.ravel()[cell[ok]] = q[ok]
    grid.line.ravel()[cell[ok]] = lines[ok]
    grid.flag.ravel()[cell[ok]] = flag[ok]


def _finish(path, cfg: CompanyConfig, grid: _Grid, names: dict, problems: _Problems) -> CompanyHistory:
    n = len(names)
    by_id = sorted(names, key=lambda k: names[k])
    perm = np.array(sorted(range(n), key=lambda i: by_id[i]), dtype=np.int64)  # column j <- discovery id perm[j]
    series = tuple(by_id[i] for i in perm)
    rows = np.flatnonzero(grid.line.any(1)) if grid.q.size else np.zeros(0, dtype=np.int64)
    cut = slice(int(rows[0]), int(rows[-1]) + 1) if rows.size else slice(0, 0)  # the grid's slack days off
    if rows.size:
        grid.origin += cut.start
    d_all = cut.stop - cut.start
    q = grid.q[cut, perm] if d_all else np.zeros((0, n))
    grid.q = None  # the permuted copies replace the grid (memory: a 100k-series file is ~1 GB of grid)
    line = grid.line[cut, perm] if d_all else np.zeros((0, n), dtype=np.int32)
    grid.line = None
    flag = grid.flag[cut, perm] if d_all else np.zeros((0, n), dtype=bool)
    grid.flag = None
    rank = np.empty(n, dtype=np.int64)
    rank[perm] = np.arange(n)
    found = {int(rank[s]): v for s, v in problems.first.items()}  # column -> (line, message)
    given = line > 0
    # a series with a bad row is reported for that row (as data.history checks values before days and outliers)
    row_bad = np.zeros(n, dtype=bool)
    row_bad[list(found)] = True
    has = given.any(0)
    first = np.where(has, given.argmax(0), 0)
    last = np.where(has, d_all - 1 - given[::-1].argmax(0), -1)
    days_of = np.arange(d_all)[:, None]
    span = (days_of >= first[None, :]) & (days_of <= last[None, :])
    missing = span & ~given
    filled = {}
    origin = grid.origin if grid.origin is not None else 0

    def day_name(i):
        return dt.date.fromordinal(origin + int(i) + _ORDINAL_EPOCH)

    if missing.any():
        counts = missing.sum(0)
        if cfg.fill == "error":
            for j in np.flatnonzero(counts * ~row_bad):
                i = int(np.argmax(missing[:, j]))
                before = i - 1 - int(np.argmax(given[:i][::-1, j]))
                after = i + int(np.argmax(given[i:, j]))
                w, s = series[j]
                _add(found, j, int(line[before, j]),
                     f"SKU {s!r} of warehouse {w!r} has no row for {day_name(i)}: its rows jump from "
                     f"{day_name(before)} (this line) to {day_name(after)} (line {int(line[after, j])}); "
                     f"{int(counts[j])} day(s) of its span {day_name(first[j])}..{day_name(last[j])} are missing: "
                     "fill them (--fill zero or --fill previous) or fix the file")
        else:
            if cfg.fill == "previous":
                src = np.where(given, days_of, 0)
                np.maximum.accumulate(src, axis=0, out=src)
                cols = np.arange(n)[None, :]
                q = np.where(missing, q[src, cols], q)
                flag = np.where(missing, flag[src, cols], flag)
            else:
                q = np.where(missing, 0.0, q)
                flag = np.where(missing, False, flag)
            filled = {series[j]: int(counts[j]) for j in np.flatnonzero(counts)}
    kept = _outliers(q, np.where(row_bad[None, :], 0, line) if row_bad.any() else line, series, cfg, found, day_name)
    if cfg.strict and found:
        j = min(found, key=lambda j: found[j])
        raise SituationDataError(found[j][1], path, found[j][0])
    excluded = np.zeros(n, dtype=bool)
    excluded[list(found)] = True
    active = span & ~excluded[None, :]
    if not active.any():
        j = min(found, key=lambda j: found[j])
        raise SituationDataError(f"every series has a problem; the first: {found[j][1]}", path, found[j][0])
    live = np.flatnonzero(active.any(1))
    lo, hi = int(live[0]), int(live[-1]) + 1
    del line, given, missing, span
    q[~active] = 0.0
    q = q[lo:hi].copy() if hi - lo < len(q) else q
    flag[~active] = False
    stockout = (flag[lo:hi].copy() if hi - lo < len(flag) else flag) if cfg.told else None
    dates = tuple(day_name(i) for i in range(lo, hi))
    report = {series[j]: str(SituationDataError(found[j][1], path, found[j][0])) for j in sorted(found)}
    warnings = []
    if not cfg.told:
        warnings.append(f"{path}: no stock-out or on-hand column (--stockout-column, --onhand-column): on a day that "
                        "sold out its quantity is the sales, a lower bound on demand, and nothing marks such days")
    if report:
        warnings.append(f"{path}: {len(report)} of {n} series excluded for bad data (held on a safe order, never "
                        "scored); the first: " + next(iter(report.values())))
    return CompanyHistory(series, dates, np.ascontiguousarray(q), stockout, np.ascontiguousarray(active[lo:hi]),
                          report, filled, kept, tuple(warnings))


def _add(found: dict, j: int, line: int, message: str) -> None:
    old = found.get(j)
    if old is None or line < old[0]:
        found[j] = (line, message)


def _outliers(q: np.ndarray, line: np.ndarray, series, cfg: CompanyConfig, found: dict, day_name,
              block: int = 4096) -> int:
    """Count (and unless allowed make problems of) quantities above outlier_factor x the series' median positive
    quantity over its given days."""
    kept = 0
    for a in range(0, q.shape[1], block):
        qb, lb = q[:, a:a + block], line[:, a:a + block]
        pos = np.where((lb > 0) & (qb > 0), qb, np.nan)
        has = ~np.isnan(pos).all(0)
        if not has.any():
            continue
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            median = np.nanmedian(pos, axis=0)
        bound = cfg.outlier_factor * np.where(has, median, np.inf)
        hits = (qb > bound[None, :]) & (lb > 0)
        kept += int(hits.sum())
        if cfg.allow_outliers:
            continue
        for jj in np.flatnonzero(hits.any(0)):
            rows = np.flatnonzero(hits[:, jj])
            i = rows[np.argmin(lb[rows, jj])]
            j = a + int(jj)
            w, s = series[j]
            _add(found, j, int(lb[i, jj]),
                 f"SKU {s!r} of warehouse {w!r} on {day_name(i)}: quantity {qb[i, jj]:g} is above the outlier bound "
                 f"{bound[jj]:g} = {cfg.outlier_factor:g} x its median daily quantity {median[jj]:g} (over its days "
                 f"with demand); {len(rows)} such row(s) in it: fix them, or keep them (--allow-outliers)")
    return kept if cfg.allow_outliers else 0


# -- situation sequences (`cogol situations from-history --warehouse-column`) ------------------------------------

@dataclass(frozen=True)
class CompanySituations:
    """Every series' windows as situation sequences of a one-SKU env, and which series and days each window is."""

    data: SituationData
    """(M, T, channels): the windows of every series, series by series, in series order."""
    env_kwargs: dict
    window_series: tuple[str, ...]
    """"warehouse/SKU" of window m."""
    window_starts: tuple[dt.date, ...]
    """First day of window m."""
    too_short: tuple[str, ...]
    """Series with fewer active days than one window (no window)."""


def company_situations(company: CompanyHistory, env: str = "inventory", env_kwargs: dict | None = None,
                       cycle: int = 1, length: int | None = None, stride: int | None = None,
                       path: PathLike | None = None) -> CompanySituations:
    """Each active series as a one-SKU history cut into windows of `length` days every `stride` days from its own
    first day (the channels `data.history.from_history` fills: sales, stock-out, cycle, calendar or demand_0). The
    env is a one-item env (lost_sales) or num_skus=1; excluded series have no windows."""
    from cogol_ros.data.history import _channel_values, _env

    if isinstance(cycle, bool) or not isinstance(cycle, int) or not 1 <= cycle <= 7:
        raise ValueError(f"cycle must be an integer 1..7 (days), got {cycle!r}")
    env, spec, kwargs = _env(env, dict(env_kwargs or {}), ("series",), path)
    length = length or spec.episode_length
    stride = stride or length
    first, last = company.first_day, company.last_day
    flags_all = company.stockout if company.stockout is not None else np.zeros(company.quantity.shape, dtype=bool)
    windows, keys, starts, short = [], [], [], []
    for j, key in enumerate(company.keys):
        if first[j] < 0:
            continue
        a, b = int(first[j]), int(last[j]) + 1
        if b - a < length:
            short.append(key)
            continue
        dates = company.dates[a:b]
        channels = _channel_values(company.quantity[a:b, j:j + 1], flags_all[a:b, j:j + 1], dates, cycle)
        daily = np.column_stack([channels[n] for n in spec.situation_names])
        for i in range(0, b - a - length + 1, stride):
            windows.append(daily[i:i + length])
            keys.append(key)
            starts.append(dates[i])
    if not windows:
        longest = int((last - first + 1)[first >= 0].max()) if (first >= 0).any() else 0
        raise SituationDataError(f"no series has a window of {length} days (the longest has {longest} active days): "
                                 "give a shorter --length", path)
    data = SituationData(np.stack(windows), spec.situation_names, None, env)
    return CompanySituations(data, kwargs, tuple(keys), tuple(starts), tuple(short))


def cmd_from_history(a, env_kwargs: dict) -> int:
    """`cogol situations from-history FILE --warehouse-column NAME`: every series' windows, and a JSON beside the
    output naming each window's series and first day."""
    import json
    import sys

    from cogol_ros import data

    if a.sku:
        raise ValueError("--sku: a company history takes every series (its problems are reported, not chosen)")
    company = company_history(a.file, CompanyConfig(
        date_column=a.date_column, warehouse_column=a.warehouse_column, sku_column=a.sku_column,
        quantity_column=a.quantity_column, stockout_column=a.stockout_column, onhand_column=a.onhand_column,
        fill=a.fill, outlier_factor=a.outlier_factor, allow_outliers=a.allow_outliers))
    for warning in company.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    cs = company_situations(company, a.env, env_kwargs, a.cycle, a.length, a.stride, a.file)
    data.save(cs.data, a.out)
    side = Path(str(a.out) + ".series.json")
    side.write_text(json.dumps({"windows": [{"series": k, "first_day": str(d)} for k, d in
                                            zip(cs.window_series, cs.window_starts)],
                                "excluded": {f"{w}/{s}": m for (w, s), m in company.problems.items()},
                                "too_short": list(cs.too_short), "env_kwargs": cs.env_kwargs}, indent=1))
    d = cs.data
    print(f"{a.file}: {company.num_series} series in {len(company.warehouses)} warehouse(s), {company.days} days "
          f"{company.dates[0]}..{company.dates[-1]}; {len(company.problems)} excluded, {len(cs.too_short)} shorter "
          f"than a window")
    print(f"wrote {d.num_sequences} sequences x {d.length} days of {d.env} to {a.out}, and which series and days each "
          f"is to {side}")
    return 0


# -- a generated company ------------------------------------------------------------------------------------------

def generate_company(warehouses: int, skus: int, days: int, seed: int = 0, start: str = "2024-01-01",
                     joins: int = 0, leaves: int = 0) -> CompanyHistory:
    """A company of `warehouses` x `skus` series over `days` days with mixed demand: each SKU's popularity
    log-uniform from 0.05 to 200 units a day (slow movers with mostly zero days to fast movers), scaled per
    warehouse (0.5-2x) and per series; Poisson or over-dispersed (negative binomial); a weekly profile on half the
    series, a level shift on a fifth, a trend on a fifth. `joins` series start later (a new SKU: first day uniform
    in the first 80% of the span), `leaves` others end earlier (delisted: last day in the last 80%). Quantities are
    demand (nothing sold out), so the history has no stock-out column."""
    for name, v, lo in (("warehouses", warehouses, 1), ("skus", skus, 1), ("days", days, 2)):
        if isinstance(v, bool) or int(v) != v or v < lo:
            raise ValueError(f"generate_company: {name} must be an integer >= {lo}, got {v!r}")
    n = warehouses * skus
    if joins < 0 or leaves < 0 or joins + leaves > n:
        raise ValueError(f"generate_company: joins and leaves must be >= 0 and at most {n} together")
    rng = np.random.default_rng(seed)
    first_date = dt.date.fromisoformat(start)
    wnames = [f"W{i + 1:0{len(str(warehouses))}d}" for i in range(warehouses)]
    snames = [f"SKU{j + 1:0{max(len(str(skus)), 5)}d}" for j in range(skus)]
    series = tuple((w, s) for w in wnames for s in snames)
    popularity = np.exp(rng.uniform(np.log(0.05), np.log(200.0), skus))
    wfactor = np.exp(rng.uniform(np.log(0.5), np.log(2.0), warehouses))
    mean = np.repeat(wfactor, skus) * np.tile(popularity, warehouses) * np.exp(rng.normal(0, 0.3, n))
    weekly = np.where(rng.random(n)[:, None] < 0.5, np.exp(rng.normal(0, 0.3, (n, 7))), 1.0)
    weekly /= weekly.mean(1, keepdims=True)
    shift_at = np.where(rng.random(n) < 0.2, rng.integers(days // 5, max(days * 4 // 5, days // 5 + 1), n), days)
    shift = np.exp(rng.uniform(np.log(0.5), np.log(2.0), n))
    trend = np.where(rng.random(n) < 0.2, rng.uniform(-0.6, 0.6, n), 0.0)
    size = np.where(rng.random(n) < 0.6, np.exp(rng.uniform(np.log(1.0), np.log(20.0), n)), np.inf)
    dow = (np.arange(days) + first_date.weekday()) % 7
    t = np.arange(days)[:, None]
    rate = (mean[None, :] * weekly[:, dow].T * np.where(t >= shift_at[None, :], shift[None, :], 1.0)
            * np.exp(trend[None, :] * t / days))
    finite = np.isfinite(size)
    lam = rate.copy()
    if finite.any():
        k = size[finite][None, :]
        lam[:, finite] = rng.gamma(np.broadcast_to(k, (days, int(finite.sum()))), 1.0) * rate[:, finite] / k
    q = rng.poisson(lam).astype(np.float64)
    active = np.ones((days, n), dtype=bool)
    moved = rng.choice(n, joins + leaves, replace=False)
    for j in moved[:joins]:
        active[:int(rng.integers(1, max(days * 4 // 5, 2))), j] = False
    for j in moved[joins:]:
        active[int(rng.integers(max(days // 5, 1), days - 1)) + 1:, j] = False
    q = np.where(active, q, 0.0)
    dates = tuple(first_date + dt.timedelta(days=i) for i in range(days))
    return CompanyHistory(series, dates, q, None, active)


def write_company_csv(history: CompanyHistory, path: PathLike, stockout_column: str = "stockout",
                      block_days: int = 32) -> None:
    """The history as a long-format CSV (date, warehouse, sku, quantity[, stockout 1/0]), one row per active
    (date, series), day by day; integer quantities written as integers, others exactly (repr)."""
    import pandas as pd

    h = history
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    wh = pd.Categorical([w for w, _ in h.series])
    sk = pd.Categorical([s for _, s in h.series])
    integral = bool(np.all(h.quantity == np.rint(h.quantity)))
    with open(path, "w", newline="") as f:
        head = ["date", "warehouse", "sku", "quantity"] + ([stockout_column] if h.stockout is not None else [])
        f.write(",".join(head) + "\n")
        for a in range(0, h.days, block_days):
            act = h.active[a:a + block_days]
            t_idx, j_idx = np.nonzero(act)
            if t_idx.size == 0:
                continue
            q = h.quantity[a:a + block_days][t_idx, j_idx]
            frame = {"date": pd.Categorical.from_codes(t_idx, [str(d) for d in h.dates[a:a + block_days]]),
                     "warehouse": wh[j_idx], "sku": sk[j_idx],
                     "quantity": q.astype(np.int64) if integral else q}
            if h.stockout is not None:
                frame[stockout_column] = h.stockout[a:a + block_days][t_idx, j_idx].astype(np.int8)
            pd.DataFrame(frame).to_csv(f, header=False, index=False, lineterminator="\n")


# -- `cogol situations generate-company` -------------------------------------------------------------------------

def add_generate_parser(ssub) -> None:
    """The `generate-company` verb on the `situations` subparsers."""
    g = ssub.add_parser("generate-company", help="write a generated company's history (warehouses x SKUs, mixed "
                                                 "demand, series joining and leaving) as a long-format CSV")
    g.add_argument("--warehouses", type=int, default=4)
    g.add_argument("--skus", type=int, default=250, help="SKUs per warehouse")
    g.add_argument("--days", type=int, default=730)
    g.add_argument("--joins", type=int, default=0, help="series that start later (new SKUs)")
    g.add_argument("--leaves", type=int, default=0, help="series that end earlier (delisted SKUs)")
    g.add_argument("--start", default="2024-01-01", help="the first date (YYYY-MM-DD)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", required=True, help=".csv (date, warehouse, sku, quantity)")
    g.set_defaults(func=cmd_generate_company)


def cmd_generate_company(a) -> int:
    h = generate_company(a.warehouses, a.skus, a.days, a.seed, a.start, a.joins, a.leaves)
    write_company_csv(h, a.out)
    print(f"wrote {a.out}: {len(h.warehouses)} warehouses x {a.skus} SKUs = {h.num_series} series, {h.days} days "
          f"{h.dates[0]}..{h.dates[-1]}, {int(h.active.sum())} rows ({a.joins} joining, {a.leaves} leaving)")
    return 0
