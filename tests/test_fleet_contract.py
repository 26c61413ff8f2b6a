"""The fleet topics' layout (cogol_ros.deploy.fleet_contract): batch bytes as rclpy writes and reads them, the series
set's JSON, membership changes, the per-row checks and the KPI rows. No rclpy context: pure functions (rclpy's
serializer only as the reference for the bytes)."""
import numpy as np
import pytest

from cogol_ros.deploy.contract import Rejected
from cogol_ros.deploy.fleet_contract import (KPI_CHANNELS, FleetKPIs, SeriesSet, bad_rows, batch_label, kpi_table,
                                             membership_change, multiarray, pack_batch, parse_label, read_batch,
                                             read_multiarray)


def _rclpy_bytes(dims, values):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    msg = Float64MultiArray(data=np.asarray(values, dtype=float).ravel().tolist())
    msg.layout.dim = [MultiArrayDimension(label=l, size=s, stride=t) for l, s, t in dims]
    return serialize_message(msg)


@pytest.mark.parametrize("labels", [("series@3:17", "onhand,in_transit_1,sales"), ("a", "bc"), ("series@0:0", "x")])
def test_batch_bytes_are_rclpys_both_ways(labels):
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    values = np.arange(12.0).reshape(4, 3) if labels[1].count(",") == 2 else np.arange(8.0).reshape(4, 2)
    rows, n = values.shape if labels[1] != "x" else (8, 1)
    values = values.reshape(rows, n)
    dims = [(labels[0], rows, rows * n), (labels[1], n, n)]
    ours = multiarray(dims, values)  # (bytes compared by what they read as: padding bytes may be anything)
    msg = deserialize_message(ours, Float64MultiArray)
    assert [d.label for d in msg.layout.dim] == list(labels) and np.array_equal(msg.data, values.ravel())
    got_dims, offset, data = read_multiarray(_rclpy_bytes(dims, values))
    assert got_dims == dims and offset == 0 and np.array_equal(data, values.ravel())
    empty = deserialize_message(multiarray([], np.zeros(0)), Float64MultiArray)
    assert not empty.layout.dim and not len(empty.data) and read_multiarray(_rclpy_bytes([], []))[0] == []


def test_a_batch_round_trips_and_its_layout_is_checked():
    v = np.random.default_rng(0).normal(size=(5, 3))
    b = read_batch(pack_batch(4, 9, ("onhand", "sales", "x"), v), "fleet_state", ("onhand", "sales", "x"), rows=5)
    assert (b.version, b.day, b.channels) == (4, 9, ("onhand", "sales", "x")) and np.array_equal(b.values, v)
    assert parse_label(batch_label(12, 0)) == (12, 0)
    for data, kind in ((pack_batch(4, 9, ("a", "b", "c"), v), "names"), (b"\x01\x00\x00\x00", "bytes"),
                       (multiarray([("series@1:1", 5, 15)], v), "layout"),
                       (multiarray([("day 3", 5, 15), ("onhand,sales,x", 3, 3)], v), "label")):
        with pytest.raises(Rejected) as e:
            read_batch(data, "fleet_state", ("onhand", "sales", "x"), rows=5)
        assert e.value.kind == kind
    with pytest.raises(Rejected) as e:
        read_batch(pack_batch(4, 9, ("onhand", "sales", "x"), v), "fleet_state", rows=6)
    assert e.value.kind == "length"


def test_the_series_set_round_trips_and_refuses_slots_out_of_range():
    s = SeriesSet(2, 30, ("A/x", "A/y", "B/x"), (0, 2), ("A", "B"), ("onhand",), ("sales",), (2,), (1,),
                  {"date": "2024-01-31"})
    back = SeriesSet.from_json(s.to_json())
    assert back == s and back.capacity == 3 and back.channels == ("onhand", "sales")
    assert back.warehouse_of().tolist() == [0, 0, 1]
    with pytest.raises(Rejected, match="outside"):
        SeriesSet.from_json(SeriesSet(1, 0, ("A/x",), (3,)).to_json())
    with pytest.raises(Rejected, match="format"):
        SeriesSet.from_json('{"version": 1}')


def test_membership_changes_name_the_joined_and_left_slots():
    j, l = membership_change(None, [True, False, True])
    assert j.tolist() == [0, 2] and l.tolist() == []
    j, l = membership_change(np.array([True, False, True]), np.array([False, True, True]))
    assert j.tolist() == [1] and l.tolist() == [0]


def test_bad_rows_are_the_nonfinite_or_negative_ones_only():
    v = np.ones((4, 3))
    v[1, 2], v[3, 0] = np.nan, -1.0
    assert bad_rows(v).tolist() == [1, 3]
    assert bad_rows(v, nonnegative=[1, 2]).tolist() == [1]  # a negative where it may be is no fault
    assert bad_rows(v, rows=np.array([0, 3])).tolist() == [3]


def test_kpi_rows_per_series_warehouse_and_total():
    k = FleetKPIs(3, np.array([0, 0, 1]), 2, warmup=1)
    out = {c: np.zeros(3) for c in ("sales", "demand", "lost_units", "arrived", "ordered", "on_hand", "profit", "held")}
    for day in range(3):
        o = dict(out, sales=np.array([2.0, 1.0, 4.0]), demand=np.array([2.0, 2.0, 4.0]), lost_units=np.array([0, 1.0, 0]),
                 on_hand=np.array([1.0, 0.0, 3.0]), profit=np.array([1.0, -1.0, 2.0]))
        k.add(np.array([0, 1, 2]) if day else np.array([0, 1]), o)
    t = kpi_table(k.rows(), ["A/x", "A/y", "B/x"], ["A", "B"])
    assert t["series"]["A/x"]["days"] == 2 and t["series"]["B/x"]["days"] == 1  # its first active day is warm-up
    assert t["series"]["A/y"]["fill_rate"] == 0.5 and t["series"]["A/x"]["profit_per_day"] == 1.0
    assert t["warehouses"]["A"]["profit"] == 0.0 and t["warehouses"]["A"]["lost_units"] == 2.0
    assert t["total"]["fill_rate"] == pytest.approx(10 / 12) and t["total"]["stock_value"] == pytest.approx(4.0)
    assert set(t["total"]) == set(KPI_CHANNELS)
    k.join([2])
    assert kpi_table(k.rows(), ["A/x", "A/y", "B/x"], ["A", "B"])["series"]["B/x"]["days"] == 0
