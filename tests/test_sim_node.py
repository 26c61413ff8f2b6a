"""The sim and feed nodes over real rclpy and DDS, driven by a tiny responder node in the test.

Each test has a fresh Context, its own namespace, and the module a random ROS domain, so tests of other
modules running at the same time do not cross-talk.
"""
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter

from cogol_ros import data
from cogol_ros.deploy.contract import parse_episode_event
from cogol_ros.envs import ReplaySource, get_spec, make_vec, situation_process
from cogol_ros.envs.inventory import InventoryConfig
from cogol_ros.learn.evaluate import rollout
from msgs_doc.ros import msg_type, qos
from node_runtime.messages import header, stamp_ns
from sim_node.feed import SituationStream
from sim_node.sim_node import SimNode
from sim_node.situation_feed import SituationFeed

DOMAIN = random.SystemRandom().randint(1, 101)
ROOT = Path(__file__).resolve().parents[1]
NAMES = list(get_spec("tracking").situation_names)
pytestmark = pytest.mark.timeout(60)


def scripted(t: int) -> float:
    return 1.3 * np.sin(0.37 * t)


def short(length: int) -> str:
    return json.dumps({"episode_length": length})


class Responder(Node):
    """Answers every state with the scripted action of its step (or with bad actions only); records
    the states, situations, rewards and episode events the sim publishes."""

    def __init__(self, ctx, ns: str, bad: bool = False):
        super().__init__("responder", context=ctx, namespace=ns)
        self.bad = bad
        self.pub = self.create_publisher(msg_type("action"), "action", qos("action"))
        self.states, self.situations, self.rewards, self.events, self.statuses = [], [], [], [], []
        self._steps: dict[str, int] = {}
        self.create_subscription(msg_type("state"), "state", self._on_state, qos("state"))
        self.create_subscription(msg_type("situation"), "situation", lambda m: self.situations.append(
            (stamp_ns(m.header), m.header.frame_id, list(m.name), list(m.position))), qos("situation"))
        self.create_subscription(msg_type("reward"), "reward", lambda m: self.rewards.append(
            (stamp_ns(m.header), m.header.frame_id, list(m.name), list(m.position))), qos("reward"))
        self.create_subscription(msg_type("episode"), "episode",
                                 lambda m: self.events.append(parse_episode_event(m.data)), qos("episode"))
        self.create_subscription(msg_type("/diagnostics"), "/diagnostics", lambda m: self.statuses.extend(
            s for s in m.status if s.name == f"{ns}/sim_node: sim"), qos("/diagnostics"))

    def status(self) -> dict[str, str]:
        """The values of the sim's latest /diagnostics status ({} before the first)."""
        return {kv.key: kv.value for kv in self.statuses[-1].values} if self.statuses else {}

    def _on_state(self, msg):
        tag = msg.header.frame_id
        t = self._steps[tag] = self._steps.get(tag, -1) + 1
        self.states.append((stamp_ns(msg.header), tag))
        action = msg_type("action")
        if not self.bad:
            return self.pub.publish(action(header=msg.header, name=["robot"], effort=[scripted(t)]))
        stamp = stamp_ns(msg.header)
        for h, name, effort in ((msg.header, ["robot"], [float("nan")]), (msg.header, ["elbow"], [0.1]),
                                (msg.header, ["robot"], [0.1, 0.2]), (msg.header, [], []),
                                (header(stamp + 1, tag), ["robot"], [0.1]), (header(stamp, "other"), ["robot"], [0.1])):
            self.pub.publish(action(header=h, name=name, effort=effort))


def namespace(name: str) -> str:
    return f"/sim_{name}_{os.getpid()}"


def make_sim(ctx, ns, **params) -> SimNode:
    return SimNode(context=ctx, namespace=ns, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def spin_until(ex, cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def run_to_end(ex, sim: SimNode, resp: Responder, episodes: int, steps: int, timeout: float = 20.0):
    """Spin until the sim finished and the responder has every reward and event."""
    ex.spin_until_future_complete(sim.finished, timeout_sec=timeout)
    assert sim.finished.done(), f"sim did not finish: {resp.status()}"
    assert spin_until(ex, lambda: len(resp.events) >= 2 * episodes and len(resp.rewards) >= episodes * steps, 5.0)


def offline_rewards(seed: int, length: int, actions=None, situations=None) -> list[float]:
    """Per-step rewards of the tracking env with z = 1.5 and the scripted (or given) actions."""
    env = make_vec("tracking", num_envs=1, z=[1.5], autoreset=False, episode_length=length)
    options = None if situations is None else {"situation_source": ReplaySource(np.asarray(situations), end="hold")}
    env.reset(seed=seed, options=options)
    out = []
    for t in range(length):
        a = np.array([[scripted(t) if actions is None else actions[t]]])
        out.append(float(env.step(a)[1][0]))
    return out


def test_lockstep_pairs_stamps_and_reproduces_the_offline_rollout(ros):
    ctx, ex, add = ros
    ns = namespace("lockstep")
    resp = add(Responder(ctx, ns))
    sim = add(make_sim(ctx, ns, z=[1.5], seed=5, episodes=2, env_kwargs=short(30)))
    run_to_end(ex, sim, resp, episodes=2, steps=30)
    stamps = [s for s, _ in resp.states]
    assert stamps == sorted(set(stamps)) and len(stamps) == 60
    assert [(s, tag) for s, tag, *_ in resp.rewards] == resp.states  # reward of step t carries its stamp and tag
    assert [(s, tag) for s, tag, *_ in resp.situations] == resp.states
    assert resp.rewards[0][2][:3] == ["reward", "distance", "ctrl_cost"]
    run = sim.loop.run
    assert run  # a process-unique run id: a restarted sim with the same seed gets fresh tags
    for k, tag in enumerate([f"ep5.{run}", f"ep6.{run}"]):
        begin, end = resp.events[2 * k], resp.events[2 * k + 1]
        ep_stamps = [s for s, t in resp.states if t == tag]
        assert begin["event"] == "begin" and begin["episode"] == tag and begin["z"] == [1.5] and begin["seed"] == 5 + k
        assert begin["stamp"] == list(divmod(ep_stamps[0], 10**9))
        assert end["event"] == "end" and end["stamp"] == list(divmod(ep_stamps[-1], 10**9))
        rewards = [r[3][0] for r in resp.rewards if r[1] == tag]
        assert rewards == offline_rewards(5 + k, 30)
        assert end["steps"] == 30 and end["safe_actions"] == 0
        assert end["return"] == pytest.approx(sum(rewards), abs=1e-9)
        steps = iter(range(30))
        sums = rollout("tracking", lambda obs, info: np.array([[scripted(next(steps))]]), np.array([1.5]),
                       episodes=1, seed=5 + k, env_kwargs={"episode_length": 30})
        assert end["return"] == float(sums["return"][0])
    assert spin_until(ex, lambda: resp.status().get("msgs_action") == "60", 3.0), resp.status()
    assert resp.status()["safe_actions"] == "0" and resp.status()["timeouts"] == "0"
    assert resp.statuses[-1].level == DiagnosticStatus.OK


def test_lockstep_timeout_applies_the_safe_action_and_bad_actions_are_counted(ros):
    ctx, ex, add = ros
    ns = namespace("timeout")
    resp = add(Responder(ctx, ns, bad=True))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=1, action_timeout=0.05, env_kwargs=short(5)))
    t0 = time.monotonic()
    run_to_end(ex, sim, resp, episodes=1, steps=5)
    assert time.monotonic() - t0 < 3.0
    end = resp.events[1]
    assert end["steps"] == 5 and end["safe_actions"] == 5
    assert [r[3][0] for r in resp.rewards] == offline_rewards(0, 5, actions=[0.0] * 5)
    assert spin_until(ex, lambda: resp.status().get("timeouts") == "5"
                      and resp.status().get("rejected_action_tag") == "5", 3.0), resp.status()
    values = resp.status()
    assert values["safe_actions"] == "5" and values["steps"] == "5"
    assert {k: values.get(f"rejected_action_{k}") for k in ("nonfinite", "names", "empty", "stamp", "tag")} == \
        {"nonfinite": "5", "names": "10", "empty": "5", "stamp": "5", "tag": "5"}
    assert resp.statuses[-1].level == DiagnosticStatus.WARN


@pytest.mark.parametrize("form", ["stamped", "raw"])
def test_external_feed_relays_good_values_and_counts_bad_ones(ros, form):
    ctx, ex, add = ros
    ns = namespace(f"feed_{form}")
    resp = add(Responder(ctx, ns))
    feeder = add(Node("feeder", context=ctx, namespace=ns))
    topic = "situation_in" if form == "stamped" else "situation_in_raw"
    pub = feeder.create_publisher(msg_type(topic), topic, qos(topic))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=1, situation_source="external", env_kwargs=short(10)))
    assert spin_until(ex, lambda: pub.get_subscription_count() > 0, 5.0)
    angles = np.linspace(0.0, 2.0, 11)
    good = [np.array([np.cos(a), np.sin(a)]) for a in angles]
    if form == "stamped":
        js = msg_type(topic)
        msgs = []
        for k, c in enumerate(good):
            msgs.append(js(header=header(10**9 * (k + 1), ""), name=NAMES[::-1], position=c[::-1].tolist()))
            if k == 3:
                msgs += [js(header=header(10**9 * k + 5, ""), name=NAMES, position=[1.0, 0.0]),    # out of order
                         js(header=header(10**9 * (k + 1), ""), name=NAMES, position=[1.0, 0.0]),  # duplicate
                         js(header=header(10**9 * (k + 9), ""), name=NAMES, position=[np.nan, 0.0]),
                         js(header=header(10**9 * (k + 9), ""), name=NAMES[:1], position=[1.0]),
                         js(header=header(10**9 * (k + 9), ""), name=["x", "y"], position=[1.0, 0.0]),
                         # 10^6 s ahead of the sim's clock: refused, and the next valid value still taken
                         js(header=header(time.time_ns() + 10**15, ""), name=NAMES, position=[1.0, 0.0]),
                         js(header=header(10**9 * k + 7, ""), name=NAMES, position=[5.0, -7.0])]  # off the circle
        expected = {"order": 1, "duplicate": 1, "nonfinite": 1, "names": 2, "future": 1, "range": 1}
    else:
        msgs = [msg_type(topic)(data=c.tolist()) for c in good]
        msgs[4:4] = [msg_type(topic)(data=d) for d in ([np.nan, 0.0], [1.0, 0.0, 0.0], [], [np.inf, 1.0], [5.0, -7.0])]
        expected = {"nonfinite": 2, "length": 1, "empty": 1, "range": 1}
    for m in msgs:
        pub.publish(m)
    run_to_end(ex, sim, resp, episodes=1, steps=10)
    relayed = [np.array(p) for *_, p in resp.situations]
    np.testing.assert_array_equal(relayed, good[:10])
    assert all(n == NAMES for _, _, n, _ in resp.situations)
    assert [r[3][0] for r in resp.rewards] == offline_rewards(0, 10, situations=good)
    assert spin_until(ex, lambda: resp.status().get(f"msgs_{topic}") == "11", 3.0), resp.status()
    counts = resp.status()
    prefix = f"rejected_{topic}_"
    assert {k[len(prefix):]: int(v) for k, v in counts.items() if k.startswith(prefix)} == expected
    assert counts["feed_gaps"] == "0" and counts["timeouts"] == "0"


def test_feed_node_on_demand_keeps_a_lockstep_sim_in_step(ros):
    ctx, ex, add = ros
    ns = namespace("pace")
    resp = add(Responder(ctx, ns))
    add(SituationFeed(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("source", value="process"), Parameter("z", value=[3.0]), Parameter("seed", value=3),
        Parameter("pace", value="state")]))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=2, situation_source="external", env_kwargs=short(15)))
    run_to_end(ex, sim, resp, episodes=2, steps=15)
    stream = SituationStream(process=situation_process("tracking"), z=[3.0], rng=np.random.default_rng(3))
    for tag in (f"ep0.{sim.loop.run}", f"ep1.{sim.loop.run}"):
        expected = [stream.next() for _ in range(16)]  # c_1..c_T published, c_{T+1} used by the last step
        stream.restart()
        np.testing.assert_array_equal([p for _, t, _, p in resp.situations if t == tag], expected[:15])
    assert spin_until(ex, lambda: resp.status().get("steps") == "30", 3.0), resp.status()  # a status after the end
    assert {k: int(resp.status()[k]) for k in ("feed_gaps", "timeouts", "queue_drops")} == \
        {"feed_gaps": 0, "timeouts": 0, "queue_drops": 0}


def test_feed_node_replays_a_file_at_its_rate_in_raw_form(ros, tmp_path):
    ctx, ex, add = ros
    ns = namespace("file")
    seqs = data.generate("tracking", np.array([[1.5], [3.5]]), num_per_z=1, length=12, seed=9)
    path = tmp_path / "situations.npz"
    data.save(seqs, path)
    resp = add(Responder(ctx, ns))
    feed = add(SituationFeed(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("source", value="file"), Parameter("file", value=str(path)), Parameter("sequence", value=1),
        Parameter("form", value="raw"), Parameter("rate", value=200)]))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=1, situation_source="external", env_kwargs=short(10)))
    run_to_end(ex, sim, resp, episodes=1, steps=10)
    np.testing.assert_array_equal([p for *_, p in resp.situations], seqs.sequences[1, :10])
    ex.spin_until_future_complete(feed.finished, timeout_sec=2.0)
    assert feed.finished.done()  # the replay ran out (12 values) and loop is off


def test_launcher_runs_a_realtime_sim_that_holds_its_rate_and_exits_after_its_episodes(ros):
    """In its own process, as deployed (`ros2 run sim_node sim_node` runs this launcher)."""
    ctx, ex, add = ros
    ns = namespace("process")
    resp = add(Responder(ctx, ns))
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"  # the launcher's python3 fallback
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), PATH=path)
    proc = subprocess.Popen(["sh", str(ROOT / "sim_node" / "bin" / "sim_node"), "--ros-args", "-p", "episodes:=2",
                             "-p", "z:=[3]", "-p", "seed:=2", "-p", "mode:=realtime", "-p", "rate:=50",
                             "-p", f"env_kwargs:='{short(25)}'", "-r", f"__ns:={ns}"],
                            env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        assert spin_until(ex, lambda: len(resp.events) >= 4 or proc.poll() is not None, 30.0)
        assert spin_until(ex, lambda: proc.poll() is not None, 10.0)  # the sim exits by itself
        assert proc.returncode == 0, proc.stdout.read().decode()
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=5)
    assert [e["event"] for e in resp.events] == ["begin", "end", "begin", "end"]
    assert [e["seed"] for e in resp.events[::2]] == [2, 3] and resp.events[0]["z"] == [3.0]
    assert [e["steps"] for e in resp.events[1::2]] == [25, 25]
    assert [(s, tag) for s, tag, *_ in resp.rewards] == resp.states  # the reward of each step carries its stamp
    stamps = np.array([s for s, _ in resp.states]) * 1e-9
    period = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
    assert period == pytest.approx(1 / 50, rel=0.1), np.diff(stamps).round(3).tolist()
    assert sum(e["safe_actions"] for e in resp.events[1::2]) <= 4  # a first step may miss its action


BURSTS = """
import sys, time, rclpy
from msgs_doc.ros import msg_type, qos
from node_runtime.messages import header
rclpy.init()
node = rclpy.create_node("burster", namespace=sys.argv[1])
pub = node.create_publisher(msg_type("situation_in"), "situation_in", qos("situation_in"))
while pub.get_subscription_count() == 0:
    time.sleep(0.01)
time.sleep(0.5)
js = msg_type("situation_in")
for burst in range(3):
    for k in range(5000):
        pub.publish(js(header=header(time.time_ns(), ""), name=["target_cos", "target_sin"], position=[1.0, 0.0]))
    time.sleep(1.0)
pub.wait_for_all_acked()
time.sleep(1.0)
"""


def test_every_message_of_a_burst_is_either_queued_or_counted_lost(ros):
    """Three bursts of 5000 situation_in messages from another process into a sim that is not stepping (no
    policy yet): each message is received (msgs_, of which beyond queue_size dropped as queue_drops) or
    reported lost by DDS (lost_situation_in, the message-lost event): none vanishes uncounted."""
    ctx, ex, add = ros
    ns = namespace("burst")
    watch = add(Responder(ctx, ns, bad=True))  # listens to /diagnostics; answers no state (none comes)
    watch.destroy_publisher(watch.pub)
    add(make_sim(ctx, ns, situation_source="external", queue_size=1000))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    proc = subprocess.Popen([sys.executable, "-c", BURSTS, ns], env=env, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        def counted():
            st = watch.status()
            return int(st.get("msgs_situation_in", 0)) + int(st.get("lost_situation_in", 0))
        assert spin_until(ex, lambda: proc.poll() is not None and counted() >= 15000, 90.0), \
            (watch.status(), proc.poll())
        st = watch.status()
        received, lost, dropped = (int(st[k]) for k in ("msgs_situation_in", "lost_situation_in", "queue_drops"))
        print(f"received {received}, lost in DDS {lost}, dropped from the queue {dropped}")
        assert received + lost == 15000, st
        assert dropped == received - 1000  # the sim's queue holds queue_size values, drops the oldest beyond
        assert proc.returncode == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()


# -- inventory: the orders placed on action_cmd, the day's per-SKU terms, the live KPIs ------------------------
INV_Z = [30.0, 0.8, 364.0, 0.8, 0.4]  # "ice cream, strong": a test pattern
INV_KW = {"num_skus": 2}
INV_T = 100  # the inventory episode (days)


def inv_target(t: int, i: int) -> float:
    """A scripted order-up-to target of SKU i on day t: sometimes below the position (order nothing),
    sometimes far above it (the order is capped at max_order)."""
    return float(max(0.0, 60.0 + 55.0 * np.sin(0.7 * t + 1.3 * i)) + (250.0 if t % 9 == 4 else 0.0))


class InventoryResponder(Node):
    """Answers each inventory state with `inv_target`; records action_cmd, warehouse, kpi and the sim's episode
    events, and the kpi node's /diagnostics."""

    def __init__(self, ctx, ns: str, k: int, kw: dict | None = None):
        super().__init__("inv_responder", context=ctx, namespace=ns)
        from cogol_ros.deploy.contract import layout

        self.lay = layout("inventory", **(kw or INV_KW))
        self.k = k
        self.pub = self.create_publisher(msg_type("action"), "action", qos("action"))
        self._steps: dict[str, int] = {}
        self.cmds, self.warehouse, self.kpis, self.events, self.kpi_status = [], [], [], [], []
        self.create_subscription(msg_type("state"), "state", self._on_state, qos("state"))
        self.create_subscription(msg_type("action_cmd"), "action_cmd", lambda m: self.cmds.append(list(m.data)),
                                 qos("action_cmd"))
        self.create_subscription(msg_type("warehouse"), "warehouse", lambda m: self.warehouse.append(
            (stamp_ns(m.header), m.header.frame_id, list(m.name), list(m.position))), qos("warehouse"))
        self.create_subscription(msg_type("kpi"), "kpi", lambda m: self.kpis.append(
            (stamp_ns(m.header), m.header.frame_id, dict(zip(m.name, m.position)))), qos("kpi"))
        self.create_subscription(msg_type("episode"), "episode",
                                 lambda m: self.events.append(parse_episode_event(m.data)), qos("episode"))
        self.create_subscription(msg_type("/diagnostics"), "/diagnostics", lambda m: self.kpi_status.extend(
            {kv.key: kv.value for kv in s.values} for s in m.status if s.name == f"{ns}/kpi_node: kpi"),
            qos("/diagnostics"))

    def _on_state(self, msg):
        t = self._steps[msg.header.frame_id] = self._steps.get(msg.header.frame_id, -1) + 1
        self.pub.publish(msg_type("action")(header=msg.header, name=list(self.lay.action_joints),
                                            effort=[inv_target(t, i) for i in range(self.k)]))


def offline_inventory(seed: int, kw: dict | None = None) -> tuple[list[dict], list[np.ndarray]]:
    """The day-by-day info and on-hand stock of the scripted targets, stepped offline."""
    env = make_vec("inventory", num_envs=1, z=INV_Z, autoreset=False, **(kw or INV_KW))
    env.reset(seed=seed)
    infos, on_hand = [], []
    for t in range(INV_T):
        obs, _, _, _, info = env.step(np.array([[inv_target(t, i) for i in range(INV_KW["num_skus"])]]))
        infos.append(info)
        on_hand.append(obs["state"][0, :INV_KW["num_skus"]].copy())
    return infos, on_hand


@pytest.mark.parametrize("action", ["order_up_to", "days_of_cover"])
def test_inventory_sim_publishes_the_orders_it_placed_and_the_days_terms(ros, action):
    """action_cmd of an inventory sim is the order placed per SKU (info["ordered"] of the offline rollout with the
    same actions, not the actions: targets in units or in days of cover), one per step; warehouse carries the
    day's per-SKU terms by name."""
    from sim_node.kpis import warehouse_names

    ctx, ex, add = ros
    ns = namespace(f"inv_orders_{action}")
    kw = {**INV_KW, "action": action}
    k, T = INV_KW["num_skus"], INV_T
    resp = add(InventoryResponder(ctx, ns, k, kw))
    sim = add(make_sim(ctx, ns, env="inventory", z=INV_Z, seed=11, episodes=2, env_kwargs=json.dumps(kw),
                       wait_for="action_cmd:1,warehouse:1"))
    ex.spin_until_future_complete(sim.finished, timeout_sec=30.0)
    assert sim.finished.done()
    assert spin_until(ex, lambda: len(resp.cmds) >= 2 * T and len(resp.warehouse) >= 2 * T
                      and len(resp.events) >= 4, 5.0)
    assert len(resp.cmds) == 2 * T and len(resp.warehouse) == 2 * T
    ends = [e for e in resp.events if e["event"] == "end"]
    assert [e["safe_actions"] for e in ends] == [0, 0]
    # each begin event says what the episode ran in, so a bag alone says how to read its actions and prices
    begins = [e for e in resp.events if e["event"] == "begin"]
    assert all(e["env"] == "inventory" and e["env_kwargs"] == kw for e in begins)
    assert all(e["config"]["unit_cost"] == InventoryConfig().unit_cost for e in begins)
    for ep in range(2):
        infos, on_hand = offline_inventory(11 + ep, kw)
        ordered = np.array([info["ordered"][0] for info in infos])
        assert (ordered == 0).any() and (ordered == 100.0).any()  # both clip bounds are exercised
        np.testing.assert_array_equal(np.array(resp.cmds[ep * T:(ep + 1) * T]), ordered)
        targets = np.array([[inv_target(t, i) for i in range(k)] for t in range(T)])
        assert np.abs(np.array(resp.cmds[ep * T:(ep + 1) * T]) - targets).max() > 1.0  # orders, not the targets
        rows = resp.warehouse[ep * T:(ep + 1) * T]
        assert all(r[2] == warehouse_names(k) for r in rows)
        assert all(r[1] == f"ep{11 + ep}.{sim.loop.run}" for r in rows)
        for t, (_, _, names, pos) in enumerate(rows):
            got = dict(zip(names, pos))
            for term in ("sales", "demand", "lost_units", "arrived", "ordered"):
                assert [got[f"{term}.sku{i}"] for i in range(k)] == infos[t][term][0].tolist(), (term, t)
            assert [got[f"on_hand.sku{i}"] for i in range(k)] == on_hand[t].tolist()
    # the warehouse stamps are the steps' (the reward's)
    assert sorted({s for s, *_ in resp.warehouse}) == [s for s, *_ in resp.warehouse]


def test_kpi_node_publishes_the_offline_kpis_of_the_same_rollout_per_sku_and_episode(ros):
    """kpi_node's `kpi` messages after each day equal cogol_ros.inventory.kpi.InventoryKPI fed the offline rollout of the same
    seed and targets up to that day (fresh per episode), and /diagnostics shows the last values."""
    from cogol_ros.inventory.kpi import InventoryKPI
    from sim_node.kpi_node import KPINode
    from sim_node.kpis import kpi_names

    ctx, ex, add = ros
    ns = namespace("inv_kpi")
    k, T = INV_KW["num_skus"], INV_T
    resp = add(InventoryResponder(ctx, ns, k))
    add(KPINode(context=ctx, namespace=ns, parameter_overrides=[Parameter("env_kwargs", value=json.dumps(INV_KW))]))
    sim = add(make_sim(ctx, ns, env="inventory", z=INV_Z, seed=4, episodes=2, env_kwargs=json.dumps(INV_KW),
                       wait_for="warehouse:2,reward:1"))
    ex.spin_until_future_complete(sim.finished, timeout_sec=30.0)
    assert sim.finished.done()
    assert spin_until(ex, lambda: len(resp.kpis) >= 2 * T and len(resp.events) >= 4, 5.0), len(resp.kpis)
    assert len(resp.kpis) == 2 * T
    assert all(list(m) == kpi_names(k) for *_, m in resp.kpis)
    assert [s for s, *_ in resp.kpis] == [s for s, *_ in resp.warehouse]  # stamped with the day's step stamp
    for ep in range(2):
        infos, on_hand = offline_inventory(4 + ep)
        ref = InventoryKPI(1, k)
        live = resp.kpis[ep * T:(ep + 1) * T]
        assert {tag for _, tag, _ in live} == {f"ep{4 + ep}.{sim.loop.run}"}
        for t in range(T):
            ref.add(infos[t], on_hand[t][None])
            per_sku, pooled = ref.per_sku(), ref.per_stream()
            got = live[t][2]
            for name in ("fill_rate", "cycle_service_level"):
                for i in range(k):
                    assert got[f"{name}.sku{i}"] == pytest.approx(per_sku[name][0, i], abs=1e-12), (name, i, t)
            for name in ("profit", "fill_rate", "cycle_service_level", "mean_on_hand"):
                assert got[name] == pytest.approx(pooled[name][0], abs=1e-9), (name, t)
            assert got["days"] == t + 1
        final = live[-1][2]
        assert final["cycle_service_level.sku0"] < 1.0 or final["cycle_service_level.sku1"] < 1.0  # losses happened
        assert final["profit"] == pytest.approx([e for e in resp.events if e["event"] == "end"][ep]["return"], abs=1e-6)
    last = live[-1][2]
    assert spin_until(ex, lambda: resp.kpi_status and resp.kpi_status[-1].get("days_total") == str(2 * T), 3.0)
    status = resp.kpi_status[-1]
    assert status["episode"] == f"ep5.{sim.loop.run}"
    for i in range(k):
        assert float(status[f"fill_rate.sku{i}"]) == pytest.approx(last[f"fill_rate.sku{i}"], abs=1e-4)
        assert float(status[f"cycle_service_level.sku{i}"]) == pytest.approx(last[f"cycle_service_level.sku{i}"],
                                                                            abs=1e-4)


def _demo_agents(tmp_path) -> tuple[str, str, bool]:
    """(checkpoint, rule file, shipped): the shipped inventory assets, or, where they are not shipped, a tiny
    COGOL checkpoint trained here and an EWMA rule file (the demo then says they are not the shipped ones)."""
    from cogol_ros.inventory.rules import make_rule, save_rule
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    assets = ROOT / "cogol_ros/assets"
    if (assets / "inventory_cogol.safetensors").is_file() and (assets / "inventory_ewma.json").is_file():
        return str(assets / "inventory_cogol.safetensors"), str(assets / "inventory_ewma.json"), True
    kw = {"action": "order_up_to"}
    cfg = TrainConfig(env="inventory", algo="cogol", total_steps=300, num_envs=2, learning_starts=200,
                      vae_pretrain_steps=5, vae_updates_per_episode=2, num_offline_per_z=2, env_kwargs=kw,
                      sac=SACConfig(hidden=(16, 16), batch_size=16))
    checkpoint = str(Trainer(cfg, tmp_path / "ckpt").run(progress=False, tensorboard=False))
    rule = save_rule(make_rule("ewma-order-up-to", {"alpha": 0.4, "theta": 1.1}, kw), tmp_path / "ewma.json")
    return checkpoint, str(rule), False


@pytest.mark.timeout(420)
def test_the_warehouse_demo_runs_both_agents_on_the_replayed_history_and_prints_their_report_kpis(tmp_path):
    """`cogol demo --skip-tracking --skip-lost-sales`: the inventory stack (feed replaying the converted warehouse history, kpi node,
    recorder) once with the checkpoint and once with the EWMA rule as a node; the printed KPIs are the reports',
    the orders are the sim's action_cmd, and the rule's profit equals the rule stepped offline on the same window."""
    from cogol_ros.deploy.bag import iter_messages
    from cogol_ros.data.history import HistoryConfig, from_history
    from cogol_ros.inventory.kpi import InventoryKPI
    from cogol_ros.learn.policy import Policy
    from cogol_ros.inventory.rules import load_rule

    checkpoint, rule, shipped = _demo_agents(tmp_path)
    out = tmp_path / "demo"
    argv = [str(ROOT / ".venv/bin/cogol"), "demo", "--skip-tracking", "--skip-lost-sales", "--out", str(out)]
    if not shipped:
        argv += ["--inventory-checkpoint", checkpoint, "--inventory-rule", rule]
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN)}
    t0 = time.monotonic()
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    wall = time.monotonic() - t0
    text = proc.stdout
    algo, rule_name = Policy.load(checkpoint).algo, load_rule(rule).name
    assert "has SKUs ice-cone, ice-stick, ice-tub (num_skus=3)" in text and "ice-cone -> demand_0" in text
    reports = {}
    for name in (algo, rule_name):
        paths = sorted(out.glob(f"report_inventory_{name}_*/report.json"))
        assert len(paths) == 1, sorted(p.name for p in out.iterdir())
        rep = json.loads(paths[0].read_text())
        reports[name] = rep
        assert f"report of {name}: {paths[0]}" in text
        (ep,) = rep["episodes"]
        assert ep["steps"] == 100 and ep["orders_source"] == "action_cmd" and ep["safe_actions"] == 0
        k = ep["kpis"]
        row = f"{name:>18}  {k['profit']:8.2f}  {k['fill_rate']:9.3f}  {k['cycle_service_level']:13.3f}"
        assert row in text, (row, text)
        assert k["profit"] == pytest.approx(ep["return"], abs=1e-6)
    if shipped:
        sel = json.loads((ROOT / "cogol_ros/assets/inventory_selection.json").read_text())
        assert f"seed {sel['seed']}, rank {sel['rank']}" in text  # which seed, beside the headline's claims
        assert f"the headline protocol {sel['headline']['protocol']!r}" in text
        assert all(f"{c['name']}: {c['mean']:+.1f}" in text for c in sel["headline"]["claims"])
    else:
        assert "is not a shipped checkpoint chosen by the rule" in text
    # the rule's run equals the rule stepped offline on the same replayed window with the same seed
    env_kwargs = dict(Policy.load(checkpoint).meta.get("env_kwargs", {}))
    h = from_history(ROOT / "cogol_ros/assets/warehouse_history.csv", env="inventory", env_kwargs=env_kwargs,
                     config=HistoryConfig(skus=("ice-cone",)))
    seq = h.data.sequences[-1]
    agent = load_rule(rule)
    sim_env = make_vec("inventory", num_envs=1, z=get_spec("inventory").z_set("test")[0], autoreset=False,
                       **env_kwargs)
    obs, _ = sim_env.reset(seed=0, options={"situation_source": ReplaySource(seq[None], end="hold")})
    agent.reset()
    profit, kpi, per_day = 0.0, InventoryKPI(1, 1), []
    for _ in range(100):
        obs, reward, _, _, info = sim_env.step(agent.step(obs["state"], obs["situation"]))
        profit += float(reward[0])
        kpi.add(info, obs["state"][:, :1])
        per_day.append({**{f"{k}.sku0": float(v[0, 0]) for k, v in kpi.per_sku().items()},
                        **{k: float(v[0]) for k, v in kpi.per_stream().items()}})
    assert reports[rule_name]["episodes"][0]["kpis"]["profit"] == pytest.approx(profit, abs=1e-6)
    # the kpi_node process of the stack: its kpi messages (recorded in the bag) are InventoryKPI of the days so far
    live = [dict(zip(m.msg.name, m.msg.position)) for m in iter_messages(reports[rule_name]["bag"], ["kpi"])]
    assert len(live) >= 90 and [d["days"] for d in live] == list(range(1, len(live) + 1))
    for got in live:
        want = per_day[int(got["days"]) - 1]
        for name in ("fill_rate.sku0", "cycle_service_level.sku0", "profit", "fill_rate", "cycle_service_level",
                     "mean_on_hand"):
            assert got[name] == pytest.approx(want[name], abs=1e-9), (name, got["days"])
    last = live[-1]
    assert (f"live on the kpi topic (kpi_node), day {last['days']:.0f}: profit {last['profit']:.2f}, fill rate "
            f"{last['fill_rate']:.3f}, cycle service {last['cycle_service_level']:.3f}") in text
    print(f"warehouse demo: {wall:.0f} s")


# -- /diagnostics counts each event once; a late joiner gets no old step, but the running episode's begin -------
def test_the_diagnostics_summary_counts_each_event_once(ros):
    """Bad actions only (every step a sim safe action, 6 rejected actions per step): the status message gives each
    kind once, with the per-kind counters' numbers and the episode events' safe actions; the breakdowns
    (safe_actions_sim, timeouts) are not added again."""
    from node_runtime.diagnostics import problem_counts, problem_summary

    ctx, ex, add = ros
    ns = namespace("diag")
    resp = add(Responder(ctx, ns, bad=True))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=2, action_timeout=0.05, env_kwargs=short(6)))
    run_to_end(ex, sim, resp, episodes=2, steps=6)
    assert spin_until(ex, lambda: resp.status().get("steps") == "12" and resp.status().get("rejected_action_tag") == "12",
                      5.0), resp.status()
    values, message = resp.status(), resp.statuses[-1].message
    safe = sum(e["safe_actions"] for e in resp.events if e["event"] == "end")
    rejected = sum(int(v) for k, v in values.items() if k.startswith("rejected_"))
    assert safe == 12 == int(values["safe_actions"]) == int(values["safe_actions_sim"]) == int(values["timeouts"])
    assert rejected == 12 * 6
    assert message == f"{safe} safe actions, {rejected} rejected", message  # not 12 + 12 + 12 + 72
    assert resp.statuses[-1].level == DiagnosticStatus.WARN
    # the rule itself: breakdowns are not events; every rejected_/lost_/dropped_ counter is
    counts = {"safe_actions": 3, "safe_actions_sim": 1, "safe_actions_policy": 2, "safe_actions_timeout": 2,
              "timeouts": 1, "rejected_action_tag": 4, "rejected_state_names": 1, "lost_state": 2, "queue_drops": 5,
              "dropped_reward": 7, "msgs_action": 99, "feed_gaps": 3}
    assert problem_counts(counts) == {"safe actions": 3, "rejected": 5, "lost": 2, "queue drops": 5, "dropped": 7}
    assert problem_summary({"msgs_action": 3, "safe_actions": 0}) == "ok"


def test_a_late_subscriber_gets_no_old_step_but_the_running_episodes_begin_event(ros):
    """Control topics are volatile: a state/action subscriber that joins a running stack hears only steps published
    after it joined (never a stale command); the episode topic is latched, so it learns the running episode."""
    ctx, ex, add = ros
    ns = namespace("late")
    resp = add(Responder(ctx, ns))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=1, mode="realtime", rate=50.0, env_kwargs=short(400)))
    assert spin_until(ex, lambda: len(resp.rewards) >= 25, 20.0)
    late = add(Node("late_joiner", context=ctx, namespace=ns))
    joined = time.time_ns()
    got: dict[str, list] = {"state": [], "action": [], "episode": []}
    late.create_subscription(msg_type("state"), "state", lambda m: got["state"].append(stamp_ns(m.header)), qos("state"))
    late.create_subscription(msg_type("action"), "action", lambda m: got["action"].append(stamp_ns(m.header)),
                             qos("action"))
    late.create_subscription(msg_type("episode"), "episode", lambda m: got["episode"].append(parse_episode_event(m.data)),
                             qos("episode"))
    assert spin_until(ex, lambda: len(got["state"]) >= 5 and len(got["action"]) >= 5 and got["episode"], 10.0), got
    old = resp.states[0][0]
    assert min(got["state"]) > old and min(got["action"]) > old
    assert min(got["state"]) > joined - 10**8 and min(got["action"]) > joined - 10**8  # nothing from before it came
    assert got["episode"][0]["event"] == "begin" and got["episode"][0]["episode"] == f"ep0.{sim.loop.run}"
    assert got["episode"][0]["names"] == {"state": ["robot"], "situation": NAMES, "action": ["robot"]}


@pytest.mark.parametrize("remapped", ["state", "action"])
def test_the_start_wait_names_the_topic_a_policy_remapped_on_one_side_lacks(ros, remapped):
    """A policy whose `state` (or `action`) is remapped and the sim's not (`-r state:=other_state` on one side only):
    the sim's start wait says which of its topics has no peer, by its full name, and not the one that has."""
    ctx, ex, add = ros
    ns = namespace(f"remap_{remapped}")
    policy = add(Node("remapped_policy", context=ctx, namespace=ns, use_global_arguments=False,
                      cli_args=["--ros-args", "-r", f"{remapped}:=other_{remapped}"]))
    policy.create_publisher(msg_type("action"), "action", qos("action"))
    policy.create_subscription(msg_type("state"), "state", lambda m: None, qos("state"))
    sim = add(make_sim(ctx, ns, z=[1.5], episodes=1))
    present = {"state": f"publisher of {ns}/action", "action": f"subscriber of {ns}/state"}[remapped]
    lacking = {"state": f"subscriber of {ns}/state", "action": f"publisher of {ns}/action"}[remapped]
    # discovery of the side that does match takes a moment; the other side never matches
    assert spin_until(ex, lambda: present not in "; ".join(sim.waiting_for()[0]), 10.0), sim.waiting_for()
    need = "; ".join(sim.waiting_for()[0])
    assert f"an active policy (no {lacking} yet)" in need, need
    assert sim._phase == "start"  # it does not step for a policy it cannot hear
