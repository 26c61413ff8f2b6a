"""Situation data from a warehouse's long-format demand export (cogol_ros.data.history, `cogol situations
from-history`): SKU order, windows, the calendar from real dates, and every refusal naming the file and line."""
import datetime as dt
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from cogol_ros import data
from cogol_ros.cli import main
from cogol_ros.data import SituationDataError
from cogol_ros.data.history import HistoryConfig, calendar_channels, from_history
from cogol_ros.envs import inventory

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "cogol_ros" / "assets" / "warehouse_history.csv"
START = dt.date(2024, 2, 26)  # 8 days over the leap day: 26 Feb .. 4 Mar 2024
CFG = HistoryConfig(length=5)


def qty(sku: str, i: int) -> int:
    return {"a": 10, "b": 20, "c": 30}[sku] + i


def rows(skus=("a", "b"), n=8, start=START, skip=(), override=None):
    """Rows sorted by date then SKU; `skip` (sku, i) pairs are left out, `override` {(sku, i): cell}."""
    out = []
    for i in range(n):
        for s in skus:
            if (s, i) not in skip:
                out.append(f"{start + dt.timedelta(days=i)},{s},{(override or {}).get((s, i), qty(s, i))}")
    return out


def write(tmp_path, lines, header="date,sku,quantity", name="history.csv"):
    path = tmp_path / name
    path.write_text("\n".join([header, *lines]) + "\n")
    return path


def line_of(i, j, k=2):
    """File line of day i, SKU j of `rows` with k SKUs (the header is line 1)."""
    return 2 + k * i + j


# -- what it makes ---------------------------------------------------------------------------------

def test_days_skus_and_calendar_become_the_env_channels(tmp_path):
    h = from_history(write(tmp_path, rows()), config=CFG)
    d = h.data
    assert d.env == "inventory" and d.z is None and h.env_kwargs == {"num_skus": 2} and h.skus == ("a", "b")
    assert d.channel_names == inventory.make_spec(num_skus=2).situation_names
    assert d.sequences.shape == (1, 5, 4)  # 8 days, windows of 5 without overlap: one, 3 days left over
    np.testing.assert_array_equal(d.sequences[0, :, 0], [qty("a", i) for i in range(5)])
    np.testing.assert_array_equal(d.sequences[0, :, 1], [qty("b", i) for i in range(5)])
    dates = [START + dt.timedelta(days=i) for i in range(5)]
    np.testing.assert_array_equal(d.sequences[0, :, 2:], calendar_channels(dates))
    assert (h.first_day, h.last_day, h.days, h.window_starts) == (START, dt.date(2024, 3, 4), 8, (START,))


def test_sku_order_is_the_order_given_default_sorted(tmp_path):
    path = write(tmp_path, rows(skus=("c", "a", "b")))
    assert from_history(path, config=CFG).skus == ("a", "b", "c")
    h = from_history(path, config=HistoryConfig(length=5, skus=("c", "a")))
    assert h.skus == ("c", "a") and h.env_kwargs == {"num_skus": 2}
    np.testing.assert_array_equal(h.data.sequences[0, :, 0], [qty("c", i) for i in range(5)])
    np.testing.assert_array_equal(h.data.sequences[0, :, 1], [qty("a", i) for i in range(5)])


def test_windows_and_stride(tmp_path):
    path = write(tmp_path, rows(n=12))
    h = from_history(path, config=HistoryConfig(length=5, stride=3))
    assert h.data.sequences.shape == (3, 5, 4)  # starts 0, 3, 6; a start at 9 would need days 9..13
    assert h.window_starts == tuple(START + dt.timedelta(days=i) for i in (0, 3, 6))
    for w, s in enumerate((0, 3, 6)):
        np.testing.assert_array_equal(h.data.sequences[w, :, 0], [qty("a", i) for i in range(s, s + 5)])
    assert from_history(path, config=CFG).data.sequences.shape == (2, 5, 4)  # stride = length: 0, 5


def test_default_length_is_the_env_episode_length():
    h = from_history(SHIPPED)
    assert h.data.length == inventory.EPISODE_LENGTH
    assert h.data.num_sequences == 731 // inventory.EPISODE_LENGTH


def test_calendar_from_real_dates_leap_and_normal_year():
    def angle(d):
        c, s = calendar_channels([d])[0]
        return math.atan2(s, c) % (2 * math.pi)

    assert angle(dt.date(2024, 3, 1)) == pytest.approx(2 * math.pi * 60 / 366)  # 31 + 29 days before it
    assert angle(dt.date(2025, 3, 1)) == pytest.approx(2 * math.pi * 59 / 365)
    assert angle(dt.date(2024, 12, 31)) == pytest.approx(2 * math.pi * 365 / 366)
    assert angle(dt.date(2025, 12, 31)) == pytest.approx(2 * math.pi * 364 / 365)
    for year in (2024, 2025):  # 1 January is the env's day 0: same point, same (cos, sin) order
        np.testing.assert_array_equal(calendar_channels([dt.date(year, 1, 1)])[0], inventory.calendar_channels(0))
    assert np.allclose(np.hypot(*calendar_channels([dt.date(2024, 5, 17)]).T), 1.0)


@pytest.mark.parametrize("year, repeats", [(2024, 2), (2025, 1)])
def test_calendar_reads_as_the_env_calendar_day(year, repeats):
    """The env's decoding of a real year's calendar walks its days 0..363 in order, a day per step except
    the one (two in a leap year) day its 364-day grid reads twice."""
    start = dt.date(year, 1, 1)
    dates = [start + dt.timedelta(days=i) for i in range((dt.date(year + 1, 1, 1) - start).days)]
    days = inventory.calendar_day(np.concatenate([np.zeros((len(dates), 1)), calendar_channels(dates)], axis=1))
    assert days[0] == 0 and days[-1] == 363 and sorted(set(days)) == list(range(364))
    assert set(np.diff(days)) == {0, 1} and int(np.sum(np.diff(days) == 0)) == repeats


def test_shipped_example_is_what_its_script_makes_and_converts():
    spec = importlib.util.spec_from_file_location("make_warehouse_history",
                                                  ROOT / "lab" / "scripts" / "make_warehouse_history.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    expected = "date,sku,quantity\n" + "".join(f"{d},{s},{q}\n" for d, s, q in script.rows())
    assert SHIPPED.read_text() == expected
    assert SHIPPED.stat().st_size < 200_000
    h = from_history(SHIPPED)
    assert h.skus == script.SKUS and (h.first_day, h.days) == (script.START, script.DAYS)
    assert h.filled == {} and h.outliers_kept == 0
    np.testing.assert_array_equal(h.data.sequences[0, :, :3], np.rint(script.demand()[:100]))


# -- fill ------------------------------------------------------------------------------------------

def test_missing_day_is_an_error_naming_the_row_before(tmp_path):
    path = write(tmp_path, rows(skip={("b", 3), ("b", 4), ("a", 6)}))
    with pytest.raises(SituationDataError, match=r"SKU 'b' has no row for 2024-02-29: its rows jump from "
                                                 r"2024-02-28 \(this line\) to 2024-03-02 .*3 day\(s\).*--fill") as e:
        from_history(path, config=CFG)
    assert e.value.path == str(path) and e.value.row == line_of(2, 1)
    assert str(e.value).startswith(f"{path}: line {line_of(2, 1)}: ")


@pytest.mark.parametrize("fill", ["zero", "previous"])
def test_missing_days_filled(tmp_path, fill):
    path = write(tmp_path, rows(skip={("b", 3), ("b", 4)}))
    h = from_history(path, config=HistoryConfig(length=5, fill=fill))
    b = h.data.sequences[0, :, 1]
    want = [qty("b", i) for i in range(5)]
    want[3] = want[4] = 0 if fill == "zero" else qty("b", 2)
    np.testing.assert_array_equal(b, want)
    assert h.filled == {"b": 2}


# -- refusals, each naming the file and the line ------------------------------------------------------

BAD = {
    # case: (rows, config kwargs, line, message)
    "unparseable date": (rows()[:3] + ["2024-02-30,b,3"] + rows()[4:], {}, 5,
                         r"unparseable date '2024-02-30' in column 'date': expected an ISO date YYYY-MM-DD"),
    "not ISO date": (["26/02/2024,a,3"] + rows()[1:], {}, 2, r"unparseable date '26/02/2024'"),
    "negative": (rows(override={("a", 2): "-30"}), {}, line_of(2, 0),
                 r"SKU 'a' on 2024-02-28: quantity -30 is negative"),
    "nan": (rows(override={("b", 1): "nan"}), {}, line_of(1, 1),
            r"SKU 'b' on 2024-02-27: quantity 'nan' is not finite"),
    "inf": (rows(override={("b", 1): "inf"}), {}, line_of(1, 1), r"quantity 'inf' is not finite"),
    "non-numeric": (rows(override={("b", 1): "12 units"}), {}, line_of(1, 1), r"non-numeric quantity '12 units'"),
    "duplicate": (rows() + [f"{START + dt.timedelta(days=3)},a,99"], {}, line_of(8, 0),
                  rf"a second row for SKU 'a' on 2024-02-29 \(the first is line {line_of(3, 0)}\)"),
    "no overlap": (rows(skus=("b",)) + rows(skus=("a",), start=START + dt.timedelta(days=8)), {}, 10,
                   r"SKU 'a' starts on 2024-03-05 \(this line\), after SKU 'b' ends on 2024-03-04 \(line 9\)"),
    "fewer days than a window": (rows(n=4), {}, line_of(3, 0),
                                 r"share 4 days, 2024-02-26..2024-02-29 .*fewer than one window of 5 days"),
    "outlier": (rows(override={("a", 4): "1e12"}), {}, line_of(4, 0),
                r"SKU 'a' on 2024-03-01: quantity 1e\+12 is above the outlier bound 700 = 50 x its median daily "
                r"quantity 14 "),
    "outlier factor": (rows(override={("a", 4): "100"}), {"outlier_factor": 5}, line_of(4, 0),
                       r"quantity 100 is above the outlier bound 70 = 5 x"),
    "too few cells": (rows()[:2] + ["2024-02-27,a"] + rows()[3:], {}, 4, "2 cells, the header has 3 columns"),
    "empty sku": (rows()[:2] + ["2024-02-27,,11"] + rows()[3:], {}, 4, "empty SKU"),
    "no rows": ([], {}, 2, "no data rows"),
    "no quantity column": (rows(), {"quantity_column": "units"}, 1,
                           r"no column 'units' in the header \(columns: date, sku, quantity\).*--quantity-column"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_refusals_name_the_file_and_the_line(tmp_path, case):
    lines, kwargs, row, match = BAD[case]
    path = write(tmp_path, lines)
    with pytest.raises(SituationDataError, match=match) as e:
        from_history(path, config=HistoryConfig(length=5, **kwargs))
    assert isinstance(e.value, ValueError)
    assert e.value.path == str(path) and e.value.row == row
    assert str(e.value).startswith(f"{path}: line {row}: ")


def test_outlier_allowed_is_kept(tmp_path):
    path = write(tmp_path, rows(override={("a", 4): "1e12"}))
    h = from_history(path, config=HistoryConfig(length=5, allow_outliers=True))
    assert h.data.sequences[0, 4, 0] == 1e12 and h.outliers_kept == 1


def test_zero_days_do_not_make_every_sale_an_outlier(tmp_path):
    """Intermittent demand: the median is taken over the days with demand, not the many zero days."""
    zeros = {("a", i): "0" for i in range(8) if i != 2}
    h = from_history(write(tmp_path, rows(override=zeros)), config=CFG)
    assert h.data.sequences[0, 2, 0] == qty("a", 2) and h.outliers_kept == 0


def test_rows_of_skus_not_taken_are_not_value_checked(tmp_path):
    path = write(tmp_path, rows(skus=("a", "b", "c"), override={("c", 1): "-5", ("c", 2): "nan"}))
    h = from_history(path, config=HistoryConfig(length=5, skus=("a", "b")))
    assert h.skus == ("a", "b")
    with pytest.raises(SituationDataError, match="quantity -5 is negative"):
        from_history(path, config=CFG)


def test_header_names_and_extra_columns(tmp_path):
    lines = [f"{r.split(',')[1]};x;{r.split(',')[0]};{r.split(',')[2]}".replace(";", ",") for r in rows()]
    path = write(tmp_path, lines, header="Article,store,Day,Sold")
    cfg = HistoryConfig(length=5, date_column="Day", sku_column="Article", quantity_column="Sold")
    assert from_history(path, config=cfg).data == from_history(write(tmp_path, rows(), name="b.csv"), config=CFG).data


def test_sku_count_and_env(tmp_path):
    path = write(tmp_path, rows())
    assert from_history(path, env_kwargs={"num_skus": 2, "lead_time": 3}, config=CFG).env_kwargs == \
        {"num_skus": 2, "lead_time": 3}
    with pytest.raises(SituationDataError, match=r"2 SKUs selected \(a, b\) but the env kwargs say num_skus=3"):
        from_history(path, env_kwargs={"num_skus": 3}, config=CFG)
    with pytest.raises(SituationDataError, match=r"no rows for SKU 'z'; the file has a, b"):
        from_history(path, config=HistoryConfig(length=5, skus=("a", "z")))
    with pytest.raises(ValueError, match="'tracking' has situation channels target_cos, target_sin; a demand "
                                         "history of 2 SKU.s. fills demand_0, demand_1, calendar_cos, calendar_sin, "
                                         "cycle_length, cycle_position, not target_cos, target_sin"):
        from_history(path, env="tracking", config=CFG)


@pytest.mark.parametrize("kwargs, match", [
    ({"fill": "mean"}, "fill must be one of"),
    ({"outlier_factor": 1.0}, "outlier_factor"),
    ({"stride": 0}, "stride"),
    ({"length": 2.5}, "length"),
    ({"skus": ("a", "a")}, "more than once: a"),
    ({"sku_column": "date"}, "must differ"),
])
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HistoryConfig(**kwargs)


# -- the command -----------------------------------------------------------------------------------

def test_cli_from_history(tmp_path, capsys):
    path = write(tmp_path, rows(n=12, skip={("a", 7)}))
    out = tmp_path / "situations.npz"
    assert main(["situations", "from-history", str(path), "--sku", "b", "--sku", "a", "--fill", "previous",
                 "--length", "5", "--stride", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "b -> demand_0, a -> demand_1" in printed and "--env-arg num_skus=2" in printed
    want = from_history(path, config=HistoryConfig(skus=("b", "a"), fill="previous", length=5, stride=2)).data
    assert data.load(out) == want and want.num_sequences == 4  # starts 0, 2, 4, 6
    assert want.sequences[3, 1, 1] == qty("a", 6)  # day 7 of a filled from day 6


def test_cli_from_history_errors_exit_2(tmp_path, capsys):
    path = write(tmp_path, rows(skip={("a", 3)}))
    out = tmp_path / "s.csv"
    assert main(["situations", "from-history", str(path), "--length", "5", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith(f"cogol: error: {path}: line {line_of(2, 0)}: SKU 'a' has no row")
    assert not out.exists()
    assert main(["situations", "from-history", str(path), "--length", "5", "--fill", "zero", "--out", str(out)]) == 0
    assert data.load(out).sequences[0, 3, 0] == 0.0


# -- censored sales: stock-out and on-hand columns ------------------------------------------------------

def censored_rows(skus=("a",), n=8, out=(), column="stockout", skip=()):
    """Rows with a stock-out flag (or an on-hand count, 0 on the stock-out days) per (sku, day i) in `out`."""
    lines = []
    for i in range(n):
        for s in skus:
            if (s, i) in skip:
                continue
            flag = (s, i) in out
            cell = ("1" if flag else "0") if column == "stockout" else ("0" if flag else "5")
            lines.append(f"{START + dt.timedelta(days=i)},{s},{qty(s, i)},{cell}")
    return lines


LOST_SALES = {"observation": "censored"}


@pytest.mark.parametrize("column", ["stockout", "on_hand"])
def test_stock_out_days_become_censored_observations(tmp_path, column):
    path = write(tmp_path, censored_rows(out={("a", 1), ("a", 4), ("a", 6)}, column=column),
                 header=f"date,sku,quantity,{column}")
    cfg = HistoryConfig(length=4, **({"stockout_column": column} if column == "stockout" else {"onhand_column": column}))
    h = from_history(path, "lost_sales", LOST_SALES, config=cfg)
    assert h.data.channel_names == ("sales", "stockout", "cycle_length", "cycle_position")
    np.testing.assert_array_equal(h.censored[:, :, 0], [[0, 1, 0, 0], [1, 0, 1, 0]])
    np.testing.assert_array_equal(h.data.sequences[:, :, 1], h.censored[:, :, 0])
    np.testing.assert_array_equal(h.data.sequences[0, :, 0], [qty("a", i) for i in range(4)])
    assert h.stockout_days == {"a": 3} and h.warnings == () and h.env_kwargs == LOST_SALES


def test_a_file_without_stock_out_information_is_warned_about(tmp_path):
    h = from_history(write(tmp_path, rows()), config=CFG)
    assert h.censored is None and len(h.warnings) == 1
    assert "no stock-out or on-hand column" in h.warnings[0] and "lower bound on demand" in h.warnings[0]
    told = from_history(write(tmp_path, censored_rows(), header="date,sku,quantity,stockout", name="t.csv"),
                        config=HistoryConfig(length=5, stockout_column="stockout"))
    assert told.warnings == () and not told.censored.any()


def test_demand_channels_carry_censored_sales_with_a_warning_counting_them(tmp_path):
    path = write(tmp_path, censored_rows(skus=("a", "b"), out={("a", 2), ("b", 0), ("b", 3)}),
                 header="date,sku,quantity,stockout")
    h = from_history(path, config=HistoryConfig(length=5, stockout_column="stockout"))
    assert h.data.channel_names[:2] == ("demand_0", "demand_1") and h.stockout_days == {"a": 1, "b": 2}
    assert len(h.warnings) == 1 and "3 stock-out day(s)" in h.warnings[0] and "--env lost_sales" in h.warnings[0]
    np.testing.assert_array_equal(h.censored[0].T, [[0, 0, 1, 0, 0], [1, 0, 0, 1, 0]])


@pytest.mark.parametrize("fill, flag", [("zero", 0), ("previous", 1)])
def test_a_filled_day_is_no_stock_out_with_zero_and_the_day_befores_with_previous(tmp_path, fill, flag):
    path = write(tmp_path, censored_rows(out={("a", 2)}, skip={("a", 3)}), header="date,sku,quantity,stockout")
    h = from_history(path, "lost_sales", LOST_SALES, config=HistoryConfig(length=5, fill=fill, stockout_column="stockout"))
    assert h.censored[0, 3, 0] == flag and h.censored[0, 2, 0]


def test_a_weekly_cycle_position_is_the_weekday(tmp_path):
    path = write(tmp_path, censored_rows(n=9), header="date,sku,quantity,stockout")
    h = from_history(path, "lost_sales", LOST_SALES, config=HistoryConfig(length=9, stockout_column="stockout", cycle=7))
    np.testing.assert_array_equal(h.data.sequences[0, :, 2], 7)
    want = [(START + dt.timedelta(days=i)).weekday() for i in range(9)]  # 26 Feb 2024 is a Monday
    np.testing.assert_array_equal(h.data.sequences[0, :, 3], want)
    assert want[0] == 0


@pytest.mark.parametrize("cell, column, match", [
    ("maybe", "stockout", r"stock-out flag 'maybe' in column 'stockout': expected 1/0"),
    ("-2", "on_hand", r"on-hand -2 in column 'on_hand' must be a number >= 0"),
    ("lots", "on_hand", r"non-numeric on-hand 'lots'"),
])
def test_bad_stock_out_or_on_hand_cells_name_the_line(tmp_path, cell, column, match):
    lines = censored_rows(column="stockout" if column == "stockout" else "on_hand")
    lines[3] = lines[3].rsplit(",", 1)[0] + "," + cell
    path = write(tmp_path, lines, header=f"date,sku,quantity,{column}")
    cfg = HistoryConfig(length=5, **({"stockout_column": column} if column == "stockout" else {"onhand_column": column}))
    with pytest.raises(SituationDataError, match=match) as e:
        from_history(path, config=cfg)
    assert e.value.row == 5


def test_censored_options_refused_when_they_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="not both"):
        HistoryConfig(stockout_column="s", onhand_column="o")
    with pytest.raises(ValueError, match="must differ"):
        HistoryConfig(stockout_column="quantity")
    with pytest.raises(ValueError, match="cycle must be"):
        HistoryConfig(cycle=8)
    path = write(tmp_path, censored_rows(skus=("a", "b")), header="date,sku,quantity,stockout")
    with pytest.raises(SituationDataError, match="env lost_sales has one item: select one SKU"):
        from_history(path, "lost_sales", LOST_SALES, config=HistoryConfig(length=5, stockout_column="stockout"))
    with pytest.raises(SituationDataError, match=r"no column 'flag' in the header.*--stockout-column"):
        from_history(path, config=HistoryConfig(length=5, stockout_column="flag"))


def test_cli_from_history_marks_stock_outs_and_warns_when_a_file_cannot_tell(tmp_path, capsys):
    path = write(tmp_path, censored_rows(out={("a", 1)}), header="date,sku,quantity,stockout")
    out = tmp_path / "h.npz"
    assert main(["situations", "from-history", str(path), "--stockout-column", "stockout", "--length", "4",
                 "--cycle", "7", "--env", "lost_sales", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "stock-out days (censored sales): a 1" in printed.out and "warning" not in printed.err
    d = data.load(out)
    assert d.channel_names == ("sales", "stockout", "cycle_length", "cycle_position")
    np.testing.assert_array_equal(d.sequences[0, :, 1], [0, 1, 0, 0])
    assert main(["situations", "from-history", str(write(tmp_path, rows(), name="plain.csv")), "--length", "5",
                 "--out", str(tmp_path / "p.npz")]) == 0
    assert "warning: " in capsys.readouterr().err
