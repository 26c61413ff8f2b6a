"""The topic contract's pure conversions (cogol_ros/deploy/contract.py), without a ROS context: vectors by
length and by name, the per-env message layouts, episode events and the rejection kinds."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cogol_ros.deploy.contract import (ContractError, Layout, Rejected, belief_names, by_name, episode_event,
                                       finite_vector, layout, load_contract, parse_episode_event)


def test_finite_vector_accepts_exactly_n_finite_values():
    v = finite_vector([[1, 2], [3, 4]], 4, "x")
    assert v.dtype == np.float64 and v.tolist() == [1.0, 2.0, 3.0, 4.0]
    for values, match in (([], "x: empty message"), ([1.0, 2.0], "x: expected 3 values, got 2"),
                          ([1.0, math.nan, 2.0], "x: NaN or Inf"), ([1.0, math.inf, 2.0], "x: NaN or Inf")):
        with pytest.raises(ContractError, match=match):
            finite_vector(values, 3, "x")


def test_by_name_reorders_into_the_expected_order():
    got = by_name(["a", "b", "c"], ["c", "a", "b"], [3.0, 1.0, 2.0], "v")
    assert got.tolist() == [1.0, 2.0, 3.0]
    cases = [(["a", "b"], [1.0], "v: 2 names but 1 values"),
             (["a", "a", "b"], [1.0, 1.0, 2.0], "v: duplicate names"),
             (["a", "b", "d"], [1.0, 2.0, 3.0], "do not match"),
             (["a", "b"], [1.0, 2.0], "do not match"),
             (["a", "b", "c"], [1.0, math.nan, 3.0], "v: NaN or Inf")]
    for names, values, match in cases:
        with pytest.raises(ContractError, match=match):
            by_name(["a", "b", "c"], names, values, "v")


def test_belief_names_are_means_then_variances():
    assert belief_names(4) == ["b.mean0", "b.mean1", "b.var0", "b.var1"]
    assert belief_names(2) == ["b.mean0", "b.var0"]


def test_tracking_layout_sends_the_angle_and_reads_it_back():
    lay = layout("tracking")
    assert lay.joints == ("robot",) and lay.action_joints == ("robot",) and lay.state_kind == "angle"
    s = np.array([math.cos(2.0), math.sin(2.0), -0.7])
    names, position, velocity = lay.state_to_joint(s)
    assert names == ["robot"] and position == pytest.approx([2.0]) and velocity == pytest.approx([-0.7])
    np.testing.assert_allclose(lay.joint_to_state(names, position, velocity), s, atol=1e-12)
    with pytest.raises(ContractError, match="state.velocity"):
        lay.joint_to_state(names, position, [])


def test_cheetah_layout_splits_positions_and_velocities():
    lay = layout("cheetah-goal")
    assert lay.state_kind == "qpos_qvel" and len(lay.joints) == 9 and lay.joints[0] == "rootx"
    assert lay.action_joints == lay.action_names and len(lay.action_joints) == 6
    s = np.arange(18, dtype=np.float64)
    names, position, velocity = lay.state_to_joint(s)
    assert names == list(lay.joints) and position == list(range(9)) and velocity == list(range(9, 18))
    # a JointState in another joint order reads back in the env's channel order
    order = np.arange(9)[::-1]
    back = lay.joint_to_state([names[i] for i in order], [position[i] for i in order], [velocity[i] for i in order])
    np.testing.assert_array_equal(back, s)


def test_inventory_layout_is_a_plain_named_vector():
    lay = layout("inventory")
    assert lay.state_kind == "vector" and lay.joints == lay.state_names
    s = np.array([5.0, 1.0, 2.0])
    names, position, velocity = lay.state_to_joint(s)
    assert names == list(lay.state_names) and position == [5.0, 1.0, 2.0] and velocity == []
    np.testing.assert_array_equal(lay.joint_to_state(names[::-1], position[::-1], []), s)
    wide = layout("inventory", num_skus=2)
    assert len(wide.state_names) > len(lay.state_names) and len(wide.action_names) == 2


def test_situation_and_action_messages_by_name_and_raw():
    lay = layout("tracking")
    assert lay.situation_from(["target_sin", "target_cos"], [0.6, 0.8]).tolist() == [0.8, 0.6]
    assert lay.situation_from_raw([0.8, 0.6]).tolist() == [0.8, 0.6]
    with pytest.raises(ContractError, match="situation_in_raw: expected 2"):
        lay.situation_from_raw([0.8])
    assert lay.action_from(["robot"], [1.5]).tolist() == [1.5]
    with pytest.raises(ContractError, match="action"):
        lay.action_from(["other"], [1.5])


def test_state_to_joint_rejects_a_wrong_length():
    with pytest.raises(ContractError, match="state: expected 3 values"):
        layout("tracking").state_to_joint(np.zeros(2))


def test_episode_events_round_trip_with_numpy_fields():
    data = episode_event("end", "ep3", (12, 500), ret=np.float32(1.5), steps=np.int64(7), z=np.array([3.0]))
    assert json.loads(data) == {"event": "end", "episode": "ep3", "stamp": [12, 500], "ret": 1.5, "steps": 7,
                                "z": [3.0]}
    assert parse_episode_event(data)["episode"] == "ep3"
    assert parse_episode_event(episode_event("begin", "ep0", (0, 0)))["event"] == "begin"
    with pytest.raises(ValueError, match="begin or end"):
        episode_event("middle", "ep0", (0, 0))
    with pytest.raises(TypeError):
        episode_event("end", "ep0", (0, 0), bad=object())
    for bad in ("not json", json.dumps([1]), json.dumps({"event": "middle", "episode": "e"}),
                json.dumps({"event": "end"})):
        with pytest.raises(ContractError, match="episode"):
            parse_episode_event(bad)


@pytest.mark.parametrize("check, kind", [
    (lambda: finite_vector([], 2, "x"), "empty"),
    (lambda: finite_vector([1.0], 2, "x"), "length"),
    (lambda: finite_vector([1.0, 2.0, 3.0], 2, "x"), "length"),
    (lambda: finite_vector([1.0, math.nan], 2, "x"), "nonfinite"),
    (lambda: by_name(["a", "b"], [], [], "x"), "empty"),
    (lambda: by_name(["a", "b"], ["a", "b"], [], "x"), "empty"),
    (lambda: by_name(["a", "b"], ["a"], [1.0, 2.0], "x"), "names"),
    (lambda: by_name(["a", "b"], ["a", "c"], [1.0, 2.0], "x"), "names"),
    (lambda: by_name(["a", "b"], ["a", "a"], [1.0, 2.0], "x"), "names"),
    (lambda: by_name(["a", "b"], ["a", "b", "c"], [1.0, 2.0, 3.0], "x"), "names"),
    (lambda: by_name(["a", "b"], ["b", "a"], [1.0, math.inf], "x"), "nonfinite"),
    (lambda: layout("tracking").situation_from(["target_cos", "target_sin"], [5.0, 7.0]), "range"),
])
def test_the_checks_raise_the_kind_they_found(check, kind):
    """What /diagnostics counts a refused message under (rejected_<topic>_<kind>) is the check's own finding."""
    with pytest.raises(Rejected) as e:
        check()
    assert e.value.kind == kind and str(e.value).startswith(("x: ", "situation: "))
    np.testing.assert_array_equal(by_name(["a", "b"], ["b", "a"], [2.0, 1.0], "x"), [1.0, 2.0])  # order is no fault


def test_the_contract_file_names_every_layout():
    contract = load_contract()
    assert {"version", "topics", "layouts"} <= set(contract)
    assert {"tracking", "cheetah-goal", "inventory"} <= set(contract["layouts"])


def test_safe_action_tags_round_trip():
    from cogol_ros.deploy.contract import safe_tag, split_tag

    assert safe_tag("ep3.ab12", "timeout") == "ep3.ab12|safe:timeout"
    assert split_tag("ep3.ab12|safe:nonfinite") == ("ep3.ab12", "nonfinite")
    assert split_tag("ep3.ab12") == ("ep3.ab12", None)
    with pytest.raises(ValueError, match="reason"):
        safe_tag("ep0", "tired")


def test_the_contract_names_each_envs_declared_situation_ranges():
    """contract.yaml lists the ranges the env modules declare (UNIT_CIRCLES, SITUATION_RANGES), and the
    layouts check exactly those (the rules cogol_ros.data.checks applies to situation files)."""
    import fnmatch
    import importlib

    from cogol_ros.deploy.contract import load_contract
    from cogol_ros.data.checks import CIRCLE_TOLERANCE
    from cogol_ros.envs import ENVS

    declared = load_contract()["layouts"]
    for env, entry in ENVS.items():
        mod = importlib.import_module(entry[1])
        ranges = declared[env]["situation_ranges"]
        assert [tuple(p) for p in ranges.get("unit_circles", [])] == list(getattr(mod, "UNIT_CIRCLES", ()))
        assert {k: tuple(v) for k, v in ranges.get("ranges", {}).items()} == \
            {k: tuple(float(x) for x in v) for k, v in getattr(mod, "SITUATION_RANGES", {}).items()}
        lay = layout(env)
        names = lay.situation_names
        assert lay.circle_tolerance == CIRCLE_TOLERANCE
        assert [(names[a], names[b]) for a, b in lay.situation_circles] == list(getattr(mod, "UNIT_CIRCLES", ()))
        for j, low, high in lay.situation_ranges:
            assert any(fnmatch.fnmatchcase(names[j], pat) and (low, high) == tuple(v)
                       for pat, v in getattr(mod, "SITUATION_RANGES", {}).items())
    lay = layout("tracking")
    np.testing.assert_array_equal(lay.situation_from(["target_cos", "target_sin"], [1.0, 0.0]), [1.0, 0.0])
    with pytest.raises(ContractError, match="off the unit circle"):
        lay.situation_from(["target_cos", "target_sin"], [5.0, -7.0])


@pytest.mark.parametrize("env, kwargs", [("tracking", {}), ("cheetah-goal", {}), ("inventory", {"num_skus": 2}),
                                         ("lost_sales", {})])
def test_a_layout_round_trips_through_json(env, kwargs):
    """What `cogol export` writes into an export (`cogol.layout`) reads back as the same layout."""
    lay = layout(env, **kwargs)
    assert Layout.from_dict(json.loads(json.dumps(lay.to_dict()))) == lay


def test_a_layout_from_data_that_is_none_is_a_contract_error():
    with pytest.raises(ContractError, match="not a message layout"):
        Layout.from_dict({"env": "tracking", "state_names": "robot_cos"})
    with pytest.raises(ContractError, match="not a message layout"):
        Layout.from_dict({"env": "tracking", "wheels": []})
