"""`cogol report BAG --out DIR` (cogol_ros/deploy/report.py): a recorded run's returns, safe actions, latencies and, for
inventory, the warehouse KPIs, checked against the committed deploy bag and against offline rollouts written
to bags here."""
import json
from pathlib import Path

import numpy as np
import pytest

from cogol_ros.deploy.bag import (JOINT_STATE, STRING, BagWriter, iter_messages, joint_state_cdr, qos_profile, string_cdr,
                           typestore)
from cogol_ros.deploy.contract import episode_event, layout, ns_to_stamp, safe_tag
from cogol_ros.envs.inventory import InventoryConfig, InventoryVec
from cogol_ros.inventory.kpi import InventoryKPI
from cogol_ros.deploy.report import ReportError, build_report, write_report

ROOT = Path(__file__).resolve().parents[1]
DEPLOY_BAG = ROOT / "lab" / "results" / "deploy" / "test-z" / "deploy_bag"
DEPLOY_JSON = ROOT / "lab" / "results" / "deploy" / "test-z" / "deploy.json"
MS = 1_000_000


def joint_cdr(names, stamp_ns, tag, position=(), velocity=(), effort=()):
    store = typestore()
    Header, Time = store.types["std_msgs/msg/Header"], store.types["builtin_interfaces/msg/Time"]
    sec, nanosec = ns_to_stamp(stamp_ns)
    msg = store.types[JOINT_STATE](header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=tag),
                                   name=list(names), position=np.asarray(position, np.float64),
                                   velocity=np.asarray(velocity, np.float64), effort=np.asarray(effort, np.float64))
    return store.serialize_cdr(msg, JOINT_STATE)


def float_array_cdr(values):
    store = typestore()
    cls = store.types["std_msgs/msg/Float64MultiArray"]
    layout_cls = store.types["std_msgs/msg/MultiArrayLayout"]
    msg = cls(layout=layout_cls(dim=[], data_offset=0), data=np.asarray(values, np.float64))
    return store.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray")


# -- tracking: the committed deploy bag ------------------------------------------------------------------

def test_deploy_bag_return_is_the_reward_sum_and_the_recorded_return(tmp_path):
    rewards = [float(m.msg.position[list(m.msg.name).index("reward")])
               for m in iter_messages(DEPLOY_BAG, ["reward"])]
    report = write_report(DEPLOY_BAG, tmp_path)
    assert report["env"] == "tracking" and report["missing"] == [] and report["notes"] == []
    (ep,) = report["episodes"]
    assert ep["steps"] == 200 == len(rewards)
    assert ep["return"] == pytest.approx(sum(rewards), abs=1e-9)
    row = json.loads(DEPLOY_JSON.read_text())["rows"][0]  # the bag holds the first run of the deploy experiment
    assert ep["seed"] == row["seed"] and ep["z"] == row["z"]
    assert ep["return"] == pytest.approx(row["ros_return"], abs=1e-9)
    assert ep["return"] == pytest.approx(ep["return_event"], abs=1e-9)
    assert ep["safe_actions"] == row["safe_actions"] == 0 and ep["unanswered_states"] == 0
    # latency: the action's log time minus that of the state it answers, all 200 actions paired by stamp
    state_log = {(m.msg.header.stamp.sec, m.msg.header.stamp.nanosec): m.timestamp
                 for m in iter_messages(DEPLOY_BAG, ["state"])}
    lat = [(m.timestamp - state_log[(m.msg.header.stamp.sec, m.msg.header.stamp.nanosec)]) / MS
           for m in iter_messages(DEPLOY_BAG, ["action"])]
    assert ep["latency_ms"]["n"] == 200
    assert ep["latency_ms"]["p50"] == pytest.approx(np.percentile(lat, 50))
    assert ep["latency_ms"]["p99"] == pytest.approx(np.percentile(lat, 99))
    assert 0 < ep["latency_ms"]["p50"] <= ep["latency_ms"]["p99"]
    assert report["belief_names"] == ["b.mean0", "b.mean1", "b.var0", "b.var1"]
    written = json.loads((tmp_path / "report.json").read_text())
    assert written["episodes"][0]["return"] == ep["return"] and written["plotted_episodes"] == [ep["tag"]]
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_tracking_series_are_the_recorded_angles_and_belief():
    report, series = build_report(DEPLOY_BAG)
    s = series[0]
    robot = np.array([m.msg.position[0] for m in iter_messages(DEPLOY_BAG, ["state"])])
    target = np.array([np.arctan2(m.msg.position[1], m.msg.position[0]) for m in iter_messages(DEPLOY_BAG, ["situation"])])
    np.testing.assert_allclose(np.angle(np.exp(1j * s["robot_angle"])), np.angle(np.exp(1j * robot)), atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * s["target_angle"])), target, atol=1e-12)
    assert np.all(np.abs(np.diff(s["target_angle"])) < np.pi)  # unwrapped: no jumps of 2 pi
    assert s["belief"].shape == (200, 4) and np.all(s["belief"][:, 2:] > 0)


def _copy_without(src, dst, drop: str):
    """The bag at src rewritten without the topic ending in `drop` (raw bytes, same log times)."""
    from cogol_ros.deploy.bag import bag_topics

    topics = {t: ty for t, (ty, _) in bag_topics(src).items() if not t.endswith("/" + drop)}
    with BagWriter(dst) as bag:
        for t, ty in topics.items():
            bag.add_topic(t, ty, [qos_profile()])
        for m in iter_messages(src, list(topics), raw=True):
            bag.write(m.topic, m.timestamp, m.msg)


def test_missing_belief_topic_omits_the_panel_and_says_so(tmp_path, capsys):
    from cogol_ros import cli

    bag = tmp_path / "no_belief"
    _copy_without(DEPLOY_BAG, bag, "belief")
    assert cli.main(["report", str(bag), "--out", str(tmp_path / "cli")]) == 0
    assert "topics not in the bag: belief (an agent without a belief" in capsys.readouterr().out  # not an error
    report = write_report(bag, tmp_path / "out")
    assert report["missing"] == ["belief"] and report["topics"]["belief"] is None
    assert any("no belief topic" in n for n in report["notes"])
    # the bag's one episode is deploy.json's first row (the node stack's return, equal to the offline one)
    recorded = json.loads(DEPLOY_JSON.read_text())["rows"][0]["ros_return"]
    assert report["episodes"][0]["return"] == pytest.approx(recorded, abs=1e-9)
    assert (tmp_path / "out" / "report.png").exists()


def test_missing_reward_topic_gives_no_return_and_says_so(tmp_path):
    bag = tmp_path / "no_reward"
    _copy_without(DEPLOY_BAG, bag, "reward")
    report = write_report(bag, tmp_path / "out")
    assert report["episodes"][0]["return"] is None and report["episodes"][0]["return_event"] is not None
    assert any("no reward topic" in n for n in report["notes"])


def test_bag_without_contract_topics_is_a_clear_error(tmp_path):
    bag = tmp_path / "other"
    with BagWriter(bag) as b:
        b.add_topic("/chatter", STRING, [qos_profile()])
        b.write("/chatter", 1, string_cdr("hello"))
    with pytest.raises(ReportError, match="none of the contract's topics"):
        build_report(bag)
    from cogol_ros import cli

    assert cli.main(["report", str(bag), "--out", str(tmp_path / "o")]) == 2
    with pytest.raises(ReportError, match="not a readable rosbag2 bag"):
        build_report(tmp_path / "no_such_bag")


# -- inventory: offline rollouts written as the sim would record them ------------------------------------

K, L = 2, 2
Z = np.array([15.0, 0.25, 7.0, 0.4, 0.20])
CONFIG = InventoryConfig(price=1.5, unit_cost=0.7, holding_cost=0.04, lost_sales_cost=0.3)
SAFE_STEP = 5
"""The step whose state no action answers: the sim's safe action (order nothing)."""
MARKED_STEP = 9
"""The step the policy answers with a marked safe action (a target of 0: order nothing)."""


def _rollout(seed: int, config: InventoryConfig):
    """One offline episode with an order-up-to rule that sometimes asks beyond the action bounds; returns what
    the sim publishes per step and the KPIs of cogol_ros.inventory.kpi computed on the env's own info."""
    env = InventoryVec(num_envs=1, z=Z, autoreset=False, num_skus=K, lead_time=L, config=config)
    obs, _ = env.reset(seed=seed)
    kpi = InventoryKPI(1, K)
    steps, t, done = [], 0, False
    rng = np.random.default_rng(seed)
    while not done:
        target = rng.uniform(0.0, 80.0, size=K) if t % 7 else np.array([400.0, -5.0])  # beyond the bounds
        sent = None if t == SAFE_STEP else np.zeros(K) if t == MARKED_STEP else target
        applied = env.spec_.safe_action() if sent is None else sent
        s, c = obs["state"][0].copy(), obs["situation"][0].copy()
        obs, reward, term, trunc, info = env.step(applied[None])
        kpi.add(info, obs["state"][:, :K])
        terms = {k: float(v[0]) for k, v in info.items()
                 if isinstance(v, np.ndarray) and v.shape == (1,) and v.dtype.kind == "f"}
        steps.append({"state": s, "situation": c, "action": sent, "reward": float(reward[0]), "terms": terms,
                      "ordered": info["ordered"][0].copy()})
        done, t = bool(term[0] or trunc[0]), t + 1
    return steps, {n: float(v[0]) for n, v in kpi.per_stream().items()}, kpi.per_sku()


def _write_inventory_bag(path, episodes, *, config: dict | None = None, action_cmd: str | None = None, drop=(),
                         safe_form: str = "by"):
    """The sim's messages of `episodes` under /wh; `safe_form` is how the end event counts the 2 safe actions:
    "int" (the old form), "by" (an int and safe_actions_by) or "dict" (counts by source in safe_actions).
    `action_cmd`: "ordered" (the order placed, one per step) or "mirror" (the action's values, the safe action's
    where none was sent)."""
    lay = layout("inventory", num_skus=K, lead_time=L)
    topics = [t for t in ("state", "situation", "action", "reward", "episode") if t not in drop]
    if action_cmd:
        topics.append("action_cmd")
    types = {"episode": STRING, "action_cmd": "std_msgs/msg/Float64MultiArray"}
    clock = 1_000_000 * 1_000_000_000
    with BagWriter(path) as bag:
        for t in topics:
            bag.add_topic(f"/wh/{t}", types.get(t, JOINT_STATE), [qos_profile()])
        for e, (seed, steps) in enumerate(episodes):
            tag = f"ep{seed}.abc"
            first = clock
            extra = {"config": config} if config is not None else {}
            if "episode" in topics:
                bag.write("/wh/episode", clock, string_cdr(episode_event("begin", tag, ns_to_stamp(clock), z=Z,
                                                                         seed=seed, **extra)))
            for t, st in enumerate(steps):
                stamp = clock = clock + 10 * MS
                if "situation" in topics:
                    bag.write("/wh/situation", stamp + 1 * MS, joint_cdr(lay.situation_names, stamp, tag, st["situation"]))
                if "state" in topics:
                    bag.write("/wh/state", stamp + 1 * MS, joint_cdr(lay.joints, stamp, tag, st["state"]))
                if "action" in topics and st["action"] is not None:
                    frame = safe_tag(tag, "timeout") if t == MARKED_STEP else tag
                    bag.write("/wh/action", stamp + (3 + t % 4) * MS, joint_cdr(lay.action_joints, stamp, frame,
                                                                            effort=st["action"]))
                if action_cmd:
                    cmd = st["ordered"] if action_cmd == "ordered" else np.zeros(K) if st["action"] is None else st["action"]
                    bag.write("/wh/action_cmd", stamp + 7 * MS, float_array_cdr(cmd))
                if "reward" in topics:
                    bag.write("/wh/reward", stamp + 8 * MS, joint_cdr(["reward", *st["terms"]], stamp, tag,
                                                                    [st["reward"], *st["terms"].values()]))
            if "episode" in topics:
                safe = {"int": {"safe_actions": 2}, "dict": {"safe_actions": {"sim": 1, "policy": 1}},
                        "by": {"safe_actions": 2, "safe_actions_by": {"sim": 1, "policy": 1}}}[safe_form]
                bag.write("/wh/episode", clock + 9 * MS, string_cdr(episode_event(
                    "end", tag, ns_to_stamp(clock), steps=len(steps), **{"return": sum(s["reward"] for s in steps)},
                    **safe)))
            clock += 100 * MS
            assert clock > first


@pytest.fixture(scope="module")
def rollouts():
    return [(seed, *_rollout(seed, CONFIG)) for seed in (3, 4)]


def test_inventory_kpis_equal_the_offline_kpis_of_the_same_rollout(tmp_path, rollouts):
    bag = tmp_path / "inv"
    cfg = {k: getattr(CONFIG, k) for k in CONFIG.__dataclass_fields__}
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts], config=cfg, safe_form="int")
    report = write_report(bag, tmp_path / "out")
    assert report["env"] == "inventory" and report["config_source"] == "episode event"
    assert report["env_kwargs"] == {"num_skus": K, "lead_time": L, "action": "order_up_to"}
    assert report["notes"] == [], report["notes"]
    for ep, (seed, steps, kpis, per_sku) in zip(report["episodes"], rollouts):
        assert ep["tag"] == f"ep{seed}.abc" and ep["steps"] == len(steps) == 100
        assert ep["return"] == pytest.approx(sum(s["reward"] for s in steps), rel=1e-12)
        assert ep["orders_source"] == "computed from action and state"
        assert set(ep["kpis"]) == set(kpis)
        for name, value in kpis.items():
            assert ep["kpis"][name] == pytest.approx(value, rel=1e-12, abs=1e-12), name
        np.testing.assert_allclose(ep["kpis_per_sku"]["fill_rate"], per_sku["fill_rate"][0], rtol=1e-12)
        assert ep["kpis"]["profit"] == pytest.approx(ep["return"], rel=1e-9)
        assert ep["reward_check"]["max_abs_diff"] < 1e-9 and ep["reward_check"]["days_compared"] == 100
        assert ep["safe_actions"] == 2 and ep["safe_actions_by"] is None  # the old int form
        assert ep["marked_safe_in_bag"] == {"timeout": 1} and ep["unanswered_states"] == 1
        assert ep["latency_ms"]["n"] == 99  # every action answers a state; one state has none
        assert ep["latency_ms"]["p50"] == pytest.approx(np.percentile([2 + t % 4 for t in range(100) if t != SAFE_STEP], 50))
        assert ep["latency_ms"]["p99"] == pytest.approx(np.percentile([2 + t % 4 for t in range(100) if t != SAFE_STEP], 99))
    _, series = build_report(bag)
    np.testing.assert_allclose(series[0]["orders"], [s["ordered"] for s in rollouts[0][1]], atol=1e-12)
    np.testing.assert_allclose(series[0]["on_hand"], [s["state"][:K] for s in rollouts[0][1]])
    np.testing.assert_allclose(series[0]["demand"], [s["situation"][:K] for s in rollouts[0][1]])


def test_inventory_action_cmd_is_the_order_placed_and_counts_by_source(tmp_path, rollouts):
    bag = tmp_path / "inv_cmd"
    cfg = {k: getattr(CONFIG, k) for k in CONFIG.__dataclass_fields__}
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts], config=cfg, action_cmd="ordered")
    report, _ = build_report(bag)
    assert report["notes"] == []
    for ep, (_, _, kpis, _) in zip(report["episodes"], rollouts):
        assert ep["orders_source"] == "action_cmd"
        assert ep["orders_check"]["max_abs_diff_action_cmd_vs_computed"] < 1e-12
        assert ep["kpis"] == pytest.approx(kpis, rel=1e-12)
        assert ep["safe_actions"] == 2 and ep["safe_actions_by"] == {"sim": 1, "policy": 1}


def test_inventory_action_cmd_mirroring_the_targets_is_not_taken_for_the_orders(tmp_path, rollouts):
    bag = tmp_path / "inv_mirror"
    cfg = {k: getattr(CONFIG, k) for k in CONFIG.__dataclass_fields__}
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts[:1]], config=cfg, action_cmd="mirror")
    report, _ = build_report(bag)
    (ep,) = report["episodes"]
    assert ep["orders_source"] == "computed from action and state"
    assert ep["kpis"] == pytest.approx(rollouts[0][2], rel=1e-12)
    assert len(report["notes"]) == 1 and "mirror" in report["notes"][0]


def test_inventory_without_the_run_prices_says_the_kpis_are_not_the_runs(tmp_path, rollouts):
    bag = tmp_path / "inv_defaults"
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts[:1]])
    report, _ = build_report(bag)
    assert report["config_source"] == "InventoryConfig defaults" and report["config"]["price"] == 1.0
    (ep,) = report["episodes"]
    assert ep["reward_check"]["max_abs_diff"] > 1e-3
    assert any("differ from the recorded ones" in n for n in report["notes"])
    assert ep["kpis"]["fill_rate"] == pytest.approx(rollouts[0][2]["fill_rate"])  # units do not depend on prices
    assert ep["kpis"]["revenue"] != pytest.approx(rollouts[0][2]["revenue"])


def test_inventory_missing_situation_omits_the_kpis_and_says_so(tmp_path, rollouts):
    bag = tmp_path / "inv_nosit"
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts[:1]], drop=("situation",))
    report = write_report(bag, tmp_path / "out")
    assert report["missing"] == ["situation", "belief"]  # a rule's stack has no belief: no note for inventory
    (ep,) = report["episodes"]
    assert "kpis" not in ep and ep["return"] == pytest.approx(sum(s["reward"] for s in rollouts[0][1]))
    assert any("no inventory KPIs: the bag has no situation" in n for n in report["notes"])
    assert (tmp_path / "out" / "report.png").exists()


def test_cli_report_writes_json_and_png(tmp_path, rollouts, capsys):
    from cogol_ros import cli

    bag = tmp_path / "inv"
    _write_inventory_bag(bag, [(seed, steps) for seed, steps, _, _ in rollouts], safe_form="dict")
    assert cli.main(["report", str(bag), "--out", str(tmp_path / "r"), "--plot-episodes", "1"]) == 0
    written = json.loads((tmp_path / "r" / "report.json").read_text())
    assert [e["tag"] for e in written["episodes"]] == ["ep3.abc", "ep4.abc"]
    assert written["plotted_episodes"] == ["ep3.abc"]
    assert [(e["safe_actions"], e["safe_actions_by"]) for e in written["episodes"]] == [(2, {"sim": 1, "policy": 1})] * 2
    assert any("details 1 of 2 episodes" in n for n in written["notes"])
    assert (tmp_path / "r" / "report.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "ep3.abc" in out and "fill rate" in out


def test_a_hand_published_message_is_left_out_with_a_note_not_made_an_episode(tmp_path, capsys):
    """`ros2 topic pub` by hand on a recorded run's topics (an action, then a state, default headers: stamp 0, no
    episode tag): the report keeps the run's one episode as it was, says what it left out, and shows no `<untagged>`
    episode with a latency paired from the two hand-made stamps (which came out negative: the action was first)."""
    from cogol_ros import cli
    from cogol_ros.deploy.bag import bag_topics

    bag = tmp_path / "with_hand_published"
    topics = {t: ty for t, (ty, _) in bag_topics(DEPLOY_BAG).items()}
    by_name = {t.rsplit("/", 1)[-1]: t for t in topics}
    with BagWriter(bag) as out:
        for t, ty in topics.items():
            out.add_topic(t, ty, [qos_profile()])
        for k, m in enumerate(iter_messages(DEPLOY_BAG, list(topics), raw=True)):
            out.write(m.topic, m.timestamp, m.msg)
            if k == 300:  # mid-run: an action, then 2 ms later a state, as a user typing them would
                out.write(by_name["action"], m.timestamp + 1, joint_cdr(["robot"], 0, "", effort=[0.5]))
                out.write(by_name["state"], m.timestamp + 2 * MS, joint_cdr(["robot"], 0, "", [0.1], [0.0]))
    original, _ = build_report(DEPLOY_BAG)
    report = write_report(bag, tmp_path / "out")
    assert [e["tag"] for e in report["episodes"]] == [e["tag"] for e in original["episodes"]]
    assert report["episodes"][0]["latency_ms"] == original["episodes"][0]["latency_ms"]
    assert report["episodes"][0]["return"] == original["episodes"][0]["return"]
    assert any("2 message(s) without an episode tag" in n and "action 1, state 1" in n for n in report["notes"])
    assert cli.main(["report", str(bag), "--out", str(tmp_path / "cli")]) == 0
    assert "<untagged>" not in capsys.readouterr().out
