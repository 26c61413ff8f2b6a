"""A company's history (cogol_ros/data/company.py): the chunked reader, its per-series checks with lines, joins and
leaves, and the generator."""
import datetime as dt
import json
import random

import numpy as np
import pytest

from cogol_ros.data import HistoryConfig, SituationDataError, daily_history
from cogol_ros.data.company import CompanyConfig, company_history, generate_company, write_company_csv

HEAD = "date,warehouse,sku,quantity\n"


def _write(path, text):
    path.write_text(text)
    return path


def _rows(days, series, value=lambda t, j: t + j + 1, start=dt.date(2024, 1, 1)):
    return "".join(f"{start + dt.timedelta(days=t)},{w},{s},{value(t, j)}\n"
                   for t in range(days) for j, (w, s) in enumerate(series))


def test_generated_company_round_trips_through_a_shuffled_csv_read_in_small_chunks(tmp_path):
    h = generate_company(3, 7, 40, seed=3, joins=4, leaves=3)
    assert h.num_series == 21 and h.days == 40 and h.warehouses == ("W1", "W2", "W3")
    assert (h.first_day > 0).sum() == 4 and (h.last_day < 39).sum() == 3
    path = tmp_path / "company.csv"
    write_company_csv(h, path)
    lines = path.read_text().splitlines()
    body = lines[1:]
    random.Random(0).shuffle(body)  # rows in any order
    path.write_text("\n".join([lines[0]] + body) + "\n")
    g = company_history(path, CompanyConfig(chunk_rows=17))
    assert g.series == h.series and g.dates == h.dates
    np.testing.assert_array_equal(g.active, h.active)
    np.testing.assert_array_equal(g.quantity, h.quantity)
    assert g.stockout is None and not g.problems
    assert any("no stock-out or on-hand column" in w for w in g.warnings)


def test_generated_demand_mixes_slow_and_fast_movers_and_is_seeded():
    h = generate_company(2, 50, 200, seed=1)
    mean = h.quantity.sum(0) / h.active.sum(0)
    assert mean.min() < 0.5 and mean.max() > 50
    np.testing.assert_array_equal(h.quantity, generate_company(2, 50, 200, seed=1).quantity)
    assert not np.array_equal(h.quantity, generate_company(2, 50, 200, seed=2).quantity)


def test_series_join_and_leave_on_their_own_dates(tmp_path):
    text = HEAD + _rows(10, [("A", "x")]) + "".join(
        f"2024-01-{d:02d},B,y,2\n" for d in range(4, 8))  # B/y joins on the 4th and leaves after the 7th
    h = company_history(_write(tmp_path / "c.csv", text))
    assert h.series == (("A", "x"), ("B", "y")) and h.days == 10
    assert h.active[:, 0].all()
    np.testing.assert_array_equal(np.flatnonzero(h.active[:, 1]), [3, 4, 5, 6])
    assert h.first_day.tolist() == [0, 3] and h.last_day.tolist() == [9, 6]
    assert h.quantity[:3, 1].sum() == 0 and h.quantity[7:, 1].sum() == 0


def test_a_series_with_bad_data_is_excluded_with_its_line_and_the_others_are_kept(tmp_path):
    good = [("W1", "ok1"), ("W2", "ok2")]
    text = HEAD + _rows(6, good)                               # lines 2..13
    text += "2024-01-01,W1,neg,1\n2024-01-02,W1,neg,-3\n"       # line 15: negative
    text += "2024-01-01,W1,dup,1\n2024-01-01,W1,dup,2\n"       # line 17: a second row
    text += "2024-01-01,W2,word,1\n2024-01-02,W2,word,lots\n"  # line 19: non-numeric
    text += "2024-01-01,W2,gap,1\n2024-01-03,W2,gap,1\n"       # line 20: a day missing after it
    text += "2024-01-0x,W2,date,1\n"                           # line 22: no date
    path = _write(tmp_path / "c.csv", text)
    h = company_history(path, CompanyConfig(chunk_rows=5))
    lines = {k: int(v.split("line ")[1].split(":")[0]) for k, v in h.problems.items()}
    assert lines == {("W1", "neg"): 15, ("W1", "dup"): 17, ("W2", "word"): 19, ("W2", "gap"): 20, ("W2", "date"): 22}
    assert "negative" in h.problems[("W1", "neg")] and "second row" in h.problems[("W1", "dup")]
    assert "non-numeric" in h.problems[("W2", "word")] and "no row for 2024-01-02" in h.problems[("W2", "gap")]
    bad = h.excluded
    assert bad.sum() == 5 and not h.active[:, bad].any() and not h.quantity[:, bad].any()
    only_good = company_history(_write(tmp_path / "g.csv", HEAD + _rows(6, good)))
    keep = [h.series.index(s) for s in good]
    np.testing.assert_array_equal(h.quantity[:, keep], only_good.quantity)
    assert h.dates == only_good.dates
    with pytest.raises(SituationDataError) as e:  # strict: the file is refused at its lowest line
        company_history(path, CompanyConfig(strict=True))
    assert e.value.row == 15 and "negative" in str(e.value)


@pytest.mark.parametrize("body, line, words", [
    ("2024-01-01,W,a,1\n2024-01-02,W,a,1,9\n", 3, "5 cells, the header has 4 columns"),
    ("2024-01-01,W,a,1\n2024-01-02, ,a,1\n", 3, "empty warehouse"),
    ("2024-01-01,W,a,1\n\n2024-01-02,W,a,1\n", 3, "blank line"),
])
def test_rows_that_belong_to_no_series_refuse_the_file_with_their_line(tmp_path, body, line, words):
    with pytest.raises(SituationDataError) as e:
        company_history(_write(tmp_path / "c.csv", HEAD + body))
    assert e.value.row == line and words in str(e.value)


def test_a_missing_column_is_named(tmp_path):
    with pytest.raises(SituationDataError) as e:
        company_history(_write(tmp_path / "c.csv", "date,sku,quantity\n2024-01-01,a,1\n"))
    assert e.value.row == 1 and "'warehouse'" in str(e.value) and "--warehouse-column" in str(e.value)


def test_fill_zero_and_previous(tmp_path):
    path = _write(tmp_path / "c.csv", HEAD + "2024-01-01,W,a,4\n2024-01-03,W,a,6\n")
    assert company_history(path, CompanyConfig(fill="zero")).quantity[:, 0].tolist() == [4, 0, 6]
    h = company_history(path, CompanyConfig(fill="previous"))
    assert h.quantity[:, 0].tolist() == [4, 4, 6] and h.filled == {("W", "a"): 1} and not h.problems


def test_outliers_exclude_a_series_unless_allowed(tmp_path):
    path = _write(tmp_path / "c.csv", HEAD + _rows(8, [("W", "a")], lambda t, j: 2) + "2024-01-09,W,a,500\n"
                  + _rows(9, [("W", "b")]))
    h = company_history(path)
    why = h.problems[("W", "a")]
    assert list(h.problems) == [("W", "a")] and "line 10" in why and "outlier" in why
    kept = company_history(path, CompanyConfig(allow_outliers=True))
    assert not kept.problems and kept.outliers_kept == 1 and kept.quantity[8, 0] == 500


def test_stockout_and_onhand_columns(tmp_path):
    text = "date,warehouse,sku,quantity,so\n2024-01-01,W,a,3,0\n2024-01-02,W,a,5,yes\n2024-01-01,W,b,1,maybe\n"
    h = company_history(_write(tmp_path / "c.csv", text), CompanyConfig(stockout_column="so"))
    assert h.stockout[:, 0].tolist() == [False, True]
    assert "stock-out flag 'maybe'" in h.problems[("W", "b")] and "line 4" in h.problems[("W", "b")]
    text = "date,warehouse,sku,quantity,left\n2024-01-01,W,a,3,0\n2024-01-02,W,a,5,2\n"
    h = company_history(_write(tmp_path / "o.csv", text), CompanyConfig(onhand_column="left"))
    assert h.stockout[:, 0].tolist() == [True, False]


def test_one_warehouse_reads_as_data_history_reads_it(tmp_path):
    """The same values, flags, fill and order as the one-warehouse reader, where the SKUs share their span."""
    rng = np.random.default_rng(0)
    rows = [(t, s, int(rng.poisson(4)), int(rng.random() < 0.2)) for t in range(30) for s in ("a", "b", "c")
            if not (s == "b" and t == 11)]
    path = tmp_path / "h.csv"
    path.write_text("date,warehouse,sku,quantity,so\n" + "".join(
        f"{dt.date(2024, 3, 1) + dt.timedelta(days=t)},W,{s},{q},{f}\n" for t, s, q, f in rows))
    one = daily_history(path, HistoryConfig(stockout_column="so", fill="previous"))
    many = company_history(path, CompanyConfig(stockout_column="so", fill="previous", chunk_rows=10))
    assert [s for _, s in many.series] == list(one.skus) and many.dates == one.dates
    np.testing.assert_array_equal(many.quantity, one.quantity)
    np.testing.assert_array_equal(many.stockout, one.stockout)


def test_generate_company_command_writes_a_readable_file(tmp_path):
    from cogol_ros.cli import main

    out = tmp_path / "co.csv"
    assert main(["situations", "generate-company", "--warehouses", "2", "--skus", "3", "--days", "20", "--joins", "1",
                 "--leaves", "1", "--out", str(out)]) == 0
    h = company_history(out)
    assert h.num_series == 6 and h.days == 20 and (h.first_day > 0).sum() == 1


def test_a_mistyped_year_refuses_the_file_with_its_line(tmp_path):
    path = _write(tmp_path / "c.csv", HEAD + _rows(5, [("W", "a")]) + "2204-01-06,W,a,1\n")
    with pytest.raises(SituationDataError) as e:
        company_history(path, CompanyConfig(chunk_rows=2))
    assert e.value.row == 7 and "mistyped year" in str(e.value)


def test_from_history_with_a_warehouse_column_cuts_each_series_as_from_history_cuts_one_sku(tmp_path, monkeypatch):
    """(The command line in the old spelling `--env-arg model=lost_sales`, with its warning; the library in the new.)"""
    from cogol_ros import envs
    from cogol_ros.cli import main
    from cogol_ros.data import from_history, load

    text = "date,warehouse,sku,quantity,so\n" + "".join(
        f"{dt.date(2024, 1, 1) + dt.timedelta(days=t)},W,{s},{(3 * t + j) % 7},{int((t + j) % 5 == 0)}\n"
        for t in range(30) for j, s in enumerate(("a", "b")) if not (s == "b" and t < 4))  # b joins on day 4
    path = _write(tmp_path / "c.csv", text)
    out = tmp_path / "sit.npz"
    monkeypatch.setattr(envs, "_warned", set())
    with pytest.warns(FutureWarning, match="old spelling of env 'lost_sales'"):
        assert main(["situations", "from-history", str(path), "--warehouse-column", "warehouse", "--stockout-column",
                     "so", "--env-arg", "model=lost_sales", "--length", "10", "--cycle", "7", "--out", str(out)]) == 0
    got = load(out)
    assert got.env == "lost_sales"
    side = json.loads((tmp_path / "sit.npz.series.json").read_text())
    assert [w["series"] for w in side["windows"]] == ["W/a"] * 3 + ["W/b"] * 2
    assert [w["first_day"] for w in side["windows"]][3] == "2024-01-05"
    for sku, rows in (("a", slice(0, 3)), ("b", slice(3, 5))):
        one = from_history(path, "lost_sales", {},
                           HistoryConfig(skus=(sku,), stockout_column="so", length=10, cycle=7))
        np.testing.assert_array_equal(got.sequences[rows], one.data.sequences)
