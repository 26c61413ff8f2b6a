"""node_runtime's start-up pieces: a publisher that holds its first messages until its subscribers are matched
(the control topics are volatile), the wait log's levels, `wait_for` entries, and the typed parameters' spellings."""
import os
import random

import pytest
from rclpy.node import Node

from helpers import spin_until
from msgs_doc.ros import msg_type, qos
from node_runtime import startup
from node_runtime.messages import header, stamp_ns
from node_runtime.startup import MatchedPublisher, WaitLog, parse_wait_for

DOMAIN = random.SystemRandom().randint(1, 101)
pytestmark = pytest.mark.timeout(60)


def test_a_matched_publisher_holds_its_first_messages_until_its_subscribers_are_there(ros):
    """want=2: three actions published while one subscriber listens reach nobody yet; once the second one is
    matched both get all three, in order, and later ones straight through."""
    ctx, ex, add = ros
    ns = f"/nr_held_{os.getpid()}"
    node = add(Node("holder", context=ctx, namespace=ns))
    pub = MatchedPublisher(node, msg_type("action"), "action", qos("action"), want=2)
    got = {"a": [], "b": []}

    def listen(key):
        n = add(Node(f"listener_{key}", context=ctx, namespace=ns))
        n.create_subscription(msg_type("action"), "action", lambda m: got[key].append(stamp_ns(m.header)), qos("action"))

    listen("a")
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    for k in range(3):
        pub.publish(msg_type("action")(header=header(k + 1, "ep0"), name=["robot"], effort=[0.0]))
    spin_until(ex, lambda: False, 0.3)
    assert got == {"a": [], "b": []} and pub.held == 3 and not pub.open
    listen("b")
    assert spin_until(ex, lambda: got["a"] == got["b"] == [1, 2, 3], 10.0), got
    pub.publish(msg_type("action")(header=header(4, "ep0"), name=["robot"], effort=[0.0]))
    assert spin_until(ex, lambda: got["a"] == got["b"] == [1, 2, 3, 4], 5.0), got
    assert pub.open and pub.held == 3


def test_a_matched_publisher_waits_for_a_subscriber_the_graph_shows_at_most_the_grace(ros, monkeypatch):
    """want=0: a subscriber on the graph that never matches (a QoS mismatch: transient local against volatile)
    holds the first message MATCH_GRACE_S, then it goes out with a warning naming the topic."""
    from rclpy.qos import DurabilityPolicy

    monkeypatch.setattr(startup, "MATCH_GRACE_S", 0.5)
    ctx, ex, add = ros
    ns = f"/nr_grace_{os.getpid()}"
    node = add(Node("holder", context=ctx, namespace=ns))
    odd = add(Node("odd", context=ctx, namespace=ns))
    latched = qos("action")
    latched.durability = DurabilityPolicy.TRANSIENT_LOCAL  # requests what a volatile publisher does not offer
    odd.create_subscription(msg_type("action"), "action", lambda m: None, latched)
    pub = MatchedPublisher(node, msg_type("action"), "action", qos("action"))
    assert spin_until(ex, lambda: node.count_subscribers(pub.topic_name) == 1, 10.0)
    pub.publish(msg_type("action")(header=header(1, "ep0"), name=["robot"], effort=[0.0]))
    assert not pub.open
    assert spin_until(ex, lambda: pub.open, 5.0)


class Logger:
    def __init__(self):
        self.lines = []

    def info(self, text):
        self.lines.append(("INFO", text))

    def warning(self, text):
        self.lines.append(("WARN", text))


def test_a_start_wait_is_info_and_a_long_one_a_warning(monkeypatch):
    now = {"t": 100.0}
    monkeypatch.setattr(startup.time, "monotonic", lambda: now["t"])
    log = Logger()
    w = WaitLog(log, "first step")
    for t in (0.0, 0.5, 1.5, 5.0, 12.0, 31.0, 35.0, 45.0):
        now["t"] = 100.0 + t
        w.waiting("an active policy")
    assert [lvl for lvl, _ in log.lines] == ["INFO", "INFO", "WARN", "INFO"]  # quiet under 1 s, INFO, WARN past 30 s
    assert log.lines[0][1] == "first step: waiting for an active policy (2 s so far)"
    assert log.lines[2][1] == "first step: still waiting after 31 s (over 30 s) for an active policy"
    w.done()
    assert log.lines[-1] == ("INFO", "first step: done waiting after 45.0 s")
    quick = WaitLog(log, "x")
    n = len(log.lines)
    quick.waiting("y")
    quick.done()
    assert len(log.lines) == n  # a short wait says nothing at all


def test_wait_for_entries_are_the_nodes_own_outputs():
    assert parse_wait_for("action:2, belief:1", ("action", "action_cmd"), ("belief",)) == {"action": 2}
    assert parse_wait_for("", ("belief",)) == {}
    for bad in ("state:1", "action:two", "action"):
        with pytest.raises(ValueError, match="wait_for: .* is not <action|action_cmd>:<count>"):
            parse_wait_for(bad, ("action", "action_cmd"), ("belief",))


def test_parameter_values_are_taken_as_their_declared_type_only_where_nothing_is_lost():
    from rclpy.parameter import Parameter

    from node_runtime.params import _NO, coerce, fmt

    T = Parameter.Type
    assert coerce(50, T.DOUBLE) == 50.0 and isinstance(coerce(50, T.DOUBLE), float)
    assert coerce([3, 1.5], T.DOUBLE_ARRAY) == [3.0, 1.5]
    assert coerce([], T.DOUBLE_ARRAY) == [] and coerce([], T.STRING_ARRAY) == []
    for value, ptype in ((True, T.DOUBLE), (True, T.INTEGER), ([True], T.DOUBLE_ARRAY), (1.0, T.DOUBLE_ARRAY),
                         ("abc", T.DOUBLE), (2.5, T.INTEGER)):
        assert coerce(value, ptype) is _NO, (value, ptype)
    import array
    assert fmt(array.array("d", [1.0, 2.5])) == "[1.0, 2.5]" and fmt("test") == "'test'"


RT_PROBE = """
import os, sys
from node_runtime.process import init_node_process
import rclpy
init_node_process([])
node = rclpy.create_node("rt_probe")  # the middleware's participant and its threads
tids = [int(t) for t in os.listdir("/proc/self/task")]
print(sorted({os.sched_getscheduler(t) for t in tids}), os.sched_getparam(0).sched_priority, len(tids))
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.parametrize("value", ["7", "", "0", "high", "120"])
def test_rt_priority_is_taken_before_the_middleware_starts_its_threads(value):
    """COGOL_RT_PRIORITY=7 (what `rt_priority:=7` gives the loop's nodes): every thread of the node process, the
    DDS ones included, runs SCHED_FIFO 7; unset, 0 or not a priority 1-99: the default scheduler, with a warning
    for a bad value. (Where the process may not take it, the node warns and runs on the default scheduler.)"""
    import subprocess
    import sys

    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), COGOL_RT_PRIORITY=value)
    out = subprocess.run([sys.executable, "-c", RT_PROBE], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    policies, prio, threads = out.stdout.split("] ")[0] + "]", *map(int, out.stdout.split("] ")[1].split())
    assert threads > 1  # the middleware's threads exist
    may = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                                                "os.sched_param(7))"], capture_output=True).returncode == 0
    if value == "7" and may:
        assert policies == f"[{os.SCHED_FIFO}]" and prio == 7, out.stderr
    else:
        assert policies == f"[{os.SCHED_OTHER}]" and prio == 0
    if value in ("high", "120"):
        assert "no SCHED_FIFO priority 1-99" in out.stderr
    elif value == "7" and not may:
        assert "cannot take SCHED_FIFO priority 7" in out.stderr


RT_STOP_PROBE = """
import os, signal
from node_runtime import process
import rclpy
process.init_node_process([])
node = rclpy.create_node("rt_stop_probe")
tids = lambda: [int(t) for t in os.listdir("/proc/self/task")]
before = sorted({os.sched_getscheduler(t) for t in tids()})
process._STOP["spinning"] = True  # as inside spin_node: a stop arms the watchdogs
process.request_stop(signal.SIGINT)
print(before, sorted({os.sched_getscheduler(t) for t in tids()}), len(tids()))
node.destroy_node()
rclpy.shutdown()
os._exit(0)  # the armed watchdog's timer would end the process 15 s later
"""


def test_a_stop_leaves_real_time_before_its_watchdogs_start():
    """A node on SCHED_FIFO (COGOL_RT_PRIORITY) that is asked to stop puts every thread back on the default scheduler
    before it arms its stop watchdogs (which inherit the main thread's): a FIFO thread spinning at the stop cannot
    starve them (a soak's policy node once ran 20 s past SIGINT until the launcher killed it)."""
    import subprocess
    import sys

    may = subprocess.run([sys.executable, "-c", "import os; os.sched_setscheduler(0, os.SCHED_FIFO, "
                                                "os.sched_param(7))"], capture_output=True).returncode == 0
    if not may:
        pytest.skip("this machine gives no SCHED_FIFO")
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), COGOL_RT_PRIORITY="7")
    out = subprocess.run([sys.executable, "-c", RT_STOP_PROBE], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    before, after = out.stdout.split("] ")[0] + "]", out.stdout.split("] ")[1] + "]"
    assert before == f"[{os.SCHED_FIFO}]" and after == f"[{os.SCHED_OTHER}]", out.stdout


LOCK_PROBE = """
from node_runtime.process import init_node_process
init_node_process()
import rclpy
node = rclpy.create_node("lock_probe")
status = dict(line.split(":", 1) for line in open("/proc/self/status"))
print(int(status["VmLck"].split()[0]), int(status["VmRSS"].split()[0]))
node.destroy_node()
rclpy.shutdown()
"""


@pytest.mark.parametrize("value", ["1", ""])
def test_lock_memory_locks_the_node_process_without_faulting_everything_in(value):
    """COGOL_LOCK_MEMORY=1 (what `realtime` gives the loop's nodes): the node process's pages are locked
    (VmLck > 0) once touched (MCL_ONFAULT: the resident set stays what it uses, under 200 MB, where locking every
    mapping would make hundreds of MB resident); unset: nothing is locked. (Where the process may not lock, the
    node warns and runs unlocked.)"""
    import subprocess
    import sys

    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), COGOL_LOCK_MEMORY=value)
    out = subprocess.run([sys.executable, "-c", LOCK_PROBE], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    locked_kb, rss_kb = map(int, out.stdout.split())
    if value != "1":
        assert locked_kb == 0
    elif "cannot lock the memory" not in out.stderr:
        assert locked_kb > 0 and rss_kb < 200 * 1024, out.stdout


def test_fast_discovery_points_fast_dds_at_the_stacks_profile_unless_one_is_set(monkeypatch):
    """The stack's processes (node_runtime.process.init_node_process, cogol_bringup.stack.up) use the profile with
    20 initial announcements; a profile the user set (either variable) is left as it is."""
    import xml.etree.ElementTree as ET

    from node_runtime.process import DISCOVERY_PROFILE, PROFILE_ENVS, fast_discovery

    for k in PROFILE_ENVS:
        monkeypatch.delenv(k, raising=False)
    fast_discovery()
    assert os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] == DISCOVERY_PROFILE
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(DISCOVERY_PROFILE).getroot()
    assert root.find(".//f:initialAnnouncements/f:count", ns).text == "20"
    monkeypatch.delenv("FASTRTPS_DEFAULT_PROFILES_FILE")
    monkeypatch.setenv("FASTDDS_DEFAULT_PROFILES_FILE", "/etc/mine.xml")
    fast_discovery()
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ


def acked_rewards(ros, name: str, n: int):
    """A reward publisher and a matched subscriber (its messages into the returned list) on one executor; `n`
    rewards published and acknowledged by the subscriber's DDS, none taken yet (nothing spun after)."""
    from node_runtime.flush import wait_all_acked

    ctx, ex, add = ros
    ns = f"/nr_{name}_{os.getpid()}"
    pub = add(Node(f"{name}_talker", context=ctx, namespace=ns)).create_publisher(
        msg_type("reward"), "reward", qos("reward"))
    got = []
    add(Node(f"{name}_listener", context=ctx, namespace=ns)).create_subscription(
        msg_type("reward"), "reward", lambda m: got.append(m), qos("reward"))
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    for k in range(n):
        pub.publish(msg_type("reward")(header=header(k + 1, "ep0"), name=["reward"], position=[0.0]))
    assert wait_all_acked({"reward": pub}, timeout=10.0) == []
    return pub, got


def test_a_flush_returns_when_all_is_acked_and_names_what_was_not_within_one_deadline(ros):
    """wait_all_acked: a reliable publisher whose subscriber holds its messages is done at once; one that never
    gets its acknowledgements is named, and two of them share the one deadline instead of waiting it each."""
    import time

    from node_runtime.flush import wait_all_acked

    pub, _ = acked_rewards(ros, "flush", 3)

    class Unheard:  # a writer whose reader never acknowledges: it waits out what it is given
        def wait_for_all_acked(self, timeout):
            time.sleep(timeout.nanoseconds * 1e-9)
            return False

    t0 = time.monotonic()
    assert wait_all_acked({"a": Unheard(), "reward": pub, "b": Unheard()}, timeout=1.0) == ["a", "b"]
    assert time.monotonic() - t0 < 1.8  # each waiting its own 1 s would take 2 s


def test_a_stop_drains_what_dds_already_delivered_and_a_busy_stream_only_for_the_bound(ros):
    """drain: messages acknowledged by the subscriber's DDS but not yet taken by the executor (a recorder that a
    stop reaches right after its publisher's last message) are all handled before it returns; a count that keeps
    moving ends it at the bound, not never."""
    import time

    from node_runtime.process import drain

    _, got = acked_rewards(ros, "drain", 20)
    ex = ros[1]
    assert got == []  # delivered, not taken: nothing spun since
    drain(ex, lambda: len(got))
    assert [stamp_ns(m.header) for m in got] == list(range(1, 21))

    class Busy:  # an executor whose node always has one more message
        n = 0

        def spin_once(self, timeout_sec):
            self.n += 1
            time.sleep(0.005)

    busy = Busy()
    t0 = time.monotonic()
    drain(busy, lambda: busy.n, quiet=0.1, bound=0.5)
    assert 0.5 <= time.monotonic() - t0 < 1.0
