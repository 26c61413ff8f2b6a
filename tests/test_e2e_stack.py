"""End to end: the nodes as separate processes over DDS, started as `ros2 run` starts them.

A lockstep episode through ROS returns exactly what `cogol eval` gets offline for the same seed and
checkpoint; a realtime run at 100 Hz holds its rate; the bag of a run reads back with the right counts.
"""
import os
import random
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

from helpers import stop_processes, wait_for_spinning
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.policy import Policy
from cogol_bringup.stack import StackConfig, executable, plan, up


PATIENT = {"action_timeout": 10.0, "input_timeout": 5.0}
"""Runs that must equal offline exactly: on a loaded machine a late answer waits instead of becoming a safe
action (the timeouts themselves are tested in test_sim_node and test_policy_nodes)."""


def domain() -> int:
    return random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)


def declared_executables() -> dict[str, list[str]]:
    """setup.py's ROS_PACKAGES: the executables each package installs under lib/<pkg>/."""
    import ast

    tree = ast.parse((Path(__file__).resolve().parents[1] / "setup.py").read_text())
    node = next(n for n in tree.body if isinstance(n, ast.Assign) and n.targets[0].id == "ROS_PACKAGES")
    return ast.literal_eval(node.value)


def test_ros_packages_are_where_ros2_run_looks():
    declared = declared_executables()
    assert {"sim_node", "situation_feed", "recorder"} <= set(declared["sim_node"])
    assert {"belief_node", "policy_node", "agent"} <= set(declared["policy_node"])
    for pkg, exes in declared.items():
        prefix = Path(get_package_prefix(pkg))
        assert (Path(get_package_share_directory(pkg)) / "package.xml").is_file()
        if not exes:  # the bringup: a launch file, no executable
            assert (Path(get_package_share_directory(pkg)) / "launch" / "cogol.launch.py").is_file()
            continue
        listed = sorted(p.name for p in (prefix / "lib" / pkg).iterdir() if os.access(p, os.X_OK))
        assert listed == sorted(exes)
        assert executable(pkg, exes[0]) == [str(prefix / "lib" / pkg / exes[0])]
    assert str(Path(os.sys.prefix)) in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep)


def test_plan_starts_recorder_first_and_sim_last(checkpoint, situational, tmp_path):
    bag = str(tmp_path / "bag")  # not yet there: a bag goes into a new folder
    names = [n for n, _ in plan(StackConfig(checkpoint, record=bag, feed="process"))]
    assert names == ["recorder", "belief_node", "policy_node", "situation_feed", "sim_node"]
    # the checkpoint's input decides: no belief part, no belief node, no belief recorded
    steps = dict(plan(StackConfig(situational, record=bag)))
    assert list(steps) == ["recorder", "policy_node", "sim_node"]
    assert "topics:=[\"state\", \"situation\", \"action\", \"reward\", \"episode\"]" in steps["recorder"]
    with pytest.raises(ValueError, match="feed"):
        plan(StackConfig(checkpoint, feed="udp"))


def test_outside_listeners_are_waited_for(checkpoint, situational):
    """A monitor subscribed to reward must hear step 1: the sim waits for it (no fixed delay anywhere); one
    subscribed to the action or the belief must hear the first of them: their node waits for it."""
    def params(cfg, node="sim_node"):
        argv = dict(plan(cfg))[node]
        return {a.split(":=")[0]: a.split(":=", 1)[1] for a in argv if ":=" in a and not a.startswith("__")}

    base, watched = params(StackConfig(checkpoint)), params(StackConfig(checkpoint, listeners={"reward": 1}))
    assert "reward" not in base["wait_for"] and "reward:1" in watched["wait_for"].split(",")
    assert not {"settle", "start_delay", "start_timeout"} & set(base)
    both = StackConfig(checkpoint, listeners={"reward": 1, "action": 2, "belief": 1})
    assert params(both)["wait_for"] == watched["wait_for"]  # the agent's topics are not the sim's to wait for
    assert params(StackConfig(checkpoint), "policy_node")["wait_for"] == "action:1"  # the sim
    assert params(both, "policy_node")["wait_for"] == "action:3" and params(both, "belief_node")["wait_for"] == "belief:2"
    composed = StackConfig(checkpoint, listeners={"action": 1, "belief": 1}, compose=True)
    assert params(composed, "agent")["wait_for"] == "belief:1,action:2"
    # the episode events: the sim counts every subscriber the stack starts (the policy's and the belief node's too,
    # composed or not), so that a recorder or the launcher is matched before the first event, not stood in for
    def episode(cfg):
        return dict(w.split(":") for w in params(cfg)["wait_for"].split(","))["episode"]
    assert episode(StackConfig(situational)) == "1" and episode(StackConfig(checkpoint)) == "2"
    assert episode(composed) == "2" and episode(StackConfig(checkpoint, record="bag")) == "3"
    assert episode(StackConfig(checkpoint, listeners={"episode": 1})) == "3"
    with pytest.raises(ValueError, match="not sim topics"):
        plan(StackConfig(checkpoint, listeners={"cmd_vel": 1}))
    with pytest.raises(ValueError, match="nor the agent's"):  # no belief node to wait for it
        plan(StackConfig(situational, listeners={"belief": 1}))


@pytest.mark.timeout(180)
@pytest.mark.parametrize("compose", [False, True], ids=["separate", "agent"])
def test_lockstep_through_ros_equals_offline_eval(checkpoint, tmp_path, compose):
    """Belief and policy nodes as two processes, or as one (`policy_node agent`, the belief handed over in
    the process): the same return as offline, the same bag."""
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    cfg = StackConfig(checkpoint, z=[3.0], seed=5, episodes=1, record=str(bag), domain_id=domain(),
                      namespace=f"/e2e_lockstep_{int(compose)}", compose=compose, **PATIENT)
    assert ("agent" in dict(plan(cfg))) == compose
    result = up(cfg, log=print, timeout=150)
    offline = evaluate_policy(Policy.load(checkpoint), "tracking", [[3.0]], episodes=1, seed=5)
    assert len(result["returns"]) == 1
    assert result["returns"][0] == pytest.approx(offline["per_z"][0]["mean"], abs=1e-9)
    assert result["episodes"][0]["safe_actions"] == 0
    assert result["episodes"][0]["safe_actions_by"] == {"sim": 0, "policy": 0}
    with AnyReader([bag]) as reader:
        counts = {}
        for conn in reader.connections:
            counts[conn.topic.rsplit("/", 1)[-1]] = counts.get(conn.topic.rsplit("/", 1)[-1], 0) + conn.msgcount
    assert counts == {"state": 200, "situation": 200, "belief": 200, "action": 200, "reward": 200, "episode": 2}
    assert result["exit_codes"]["recorder"] == 0


@pytest.mark.timeout(180)
def test_realtime_at_100hz_holds_its_rate(checkpoint, tmp_path):
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "bag"
    result = up(StackConfig(checkpoint, z=[1.5], seed=1, episodes=1, mode="realtime", rate=100.0, record=str(bag),
                            domain_id=domain(), namespace="/e2e_realtime"), log=print, timeout=150)
    assert len(result["returns"]) == 1
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("/reward")]
        stamps = np.array([reader.deserialize(raw, c.msgtype).header.stamp.sec * 1e9
                           + reader.deserialize(raw, c.msgtype).header.stamp.nanosec
                           for c, _, raw in reader.messages(connections=conns)])
    periods = np.diff(stamps) / 1e9
    assert len(stamps) == 200
    assert np.median(periods) == pytest.approx(0.01, rel=0.1)
    assert (stamps[-1] - stamps[0]) / 1e9 == pytest.approx(199 * 0.01, rel=0.1)
    # the policy answered in time for most steps: fewer than half are safe actions (on a slow machine the first
    # steps, while the nodes' first inference calls warm up, can all be: 39 of 200 in one quiet CI run; a
    # 10-minute soak's steady state is in docs/benchmarks.md)
    assert result["episodes"][0]["safe_actions"] < 100


@pytest.mark.timeout(180)
def test_feed_replaying_test_situations_equals_offline(checkpoint, tmp_path):
    """Swap in a live feed: a feed node replays an offline test sequence into the sim's external
    situation input; the return equals the offline evaluation on the same sequence and seed."""
    from cogol_ros import data
    from cogol_ros.learn.evaluate import evaluate_on_sequence

    d = data.generate("tracking", np.array([[3.5]]), 1, 200, seed=42)
    path = tmp_path / "test_situations.csv"
    data.save(d, path)
    result = up(StackConfig(checkpoint, z=[3.5], seed=9, episodes=1, feed=f"file:{path}", domain_id=domain(),
                            namespace="/e2e_feed", **PATIENT), log=print, timeout=150)
    offline = evaluate_on_sequence(Policy.load(checkpoint), "tracking", np.array([3.5]), d.sequences[0], seed=9)
    assert result["returns"][0] == pytest.approx(offline["return"], abs=1e-9)
    assert result["episodes"][0]["safe_actions"] == 0


def wait_for_nodes(domain_id: int, names: set[str], timeout: float) -> None:
    """Block until every node of `names` is in the ROS graph of `domain_id`."""
    import time

    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("e2e_graph_watch", context=ctx)
    try:
        deadline = time.monotonic() + timeout
        while not names <= set(node.get_node_names()):
            assert time.monotonic() < deadline, f"nodes up: {sorted(node.get_node_names())}, wanted {sorted(names)}"
            time.sleep(0.2)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_nodes_exit_cleanly_on_signals(checkpoint, sig):
    """Stopping a node (Ctrl-C, or a supervisor's SIGTERM) ends it with code 0 and no traceback, by
    itself: a stop the watchdog had to force exits non-zero and fails this test."""
    import signal
    import subprocess
    import time

    dom = domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    cmds = {"belief_node": executable("policy_node", "belief_node") + ["--ros-args", "-p", f"agent:={checkpoint}"],
            "policy_node": executable("policy_node", "policy_node") + ["--ros-args", "-p", f"agent:={checkpoint}"],
            "sim_node": executable("sim_node", "sim_node"),  # both wait for ever for their partners
            "situation_feed": executable("sim_node", "situation_feed")}
    procs = {n: subprocess.Popen(c, env=env, stderr=subprocess.PIPE, text=True) for n, c in cmds.items()}
    try:
        # built and spinning (its checkpoint loaded: a stop while a node loads waits for the load, test_stack_stops)
        wait_for_spinning(dom, {"belief", "policy", "sim", "situation_feed"}, timeout=120)
        time.sleep(1.0)
        for p in procs.values():
            p.send_signal(getattr(signal, sig))
        for name, p in procs.items():
            try:
                _, err = p.communicate(timeout=30)
            except subprocess.TimeoutExpired:  # ask for its threads' stacks (SIGUSR1), then end it
                p.send_signal(signal.SIGUSR1)
                time.sleep(1.0)
                p.kill()
                _, err = p.communicate()
                pytest.fail(f"{name} still ran 30 s after {sig}; its threads were at:\n{err[-6000:]}")
            assert "did not finish within" not in err, (name, "the stop watchdog forced the exit", err[-3000:])
            assert p.returncode == 0, (name, err[-2000:])
            assert "Traceback" not in err, (name, err[-2000:])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()


@pytest.mark.timeout(120)
def test_sigusr1_prints_a_running_nodes_stacks_and_it_goes_on(checkpoint):
    """SIGUSR1 (how one finds where a node that will not stop waits) dumps every thread's Python stack to
    stderr and leaves the node running: a stop signal afterwards still ends it with code 0."""
    import signal
    import subprocess
    import time

    dom = domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    p = subprocess.Popen(executable("policy_node", "policy_node") + ["--ros-args", "-p", f"agent:={checkpoint}"],
                         env=env, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_nodes(dom, {"policy_node"}, timeout=90)
        p.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        assert p.poll() is None
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 0, err[-2000:]
        assert "most recent call first" in err and "thread 0x" in err.lower(), err[-3000:]  # where it was: start-up or spin
    finally:
        if p.poll() is None:
            p.kill()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_node_whose_teardown_hangs_still_exits_after_a_stop_signal(sig):
    """The stop watchdog: a process that got a stop signal and is then stuck (here: sleeping where the
    teardown would run) exits after the grace time with code 128 + the signal (not 0: a supervisor tells
    it from a clean stop) and every thread's stack on stderr."""
    import signal
    import subprocess
    import sys
    import time

    code = ("import os, signal, time\n"
            "from node_runtime import process\n"
            "process.STOP_GRACE_S = 0.5\n"
            "process.init_node_process()\n"
            "process._STOP['spinning'] = True  # spun, now stopping (a signal before spinning exits at once)\n"
            f"os.kill(os.getpid(), signal.{sig})\n"
            "time.sleep(0.1)\n"
            "assert process._STOP['requested']\n"
            "time.sleep(60)  # a hung teardown\n")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=40,
                          env=dict(os.environ, ROS_DOMAIN_ID=str(domain())))
    assert proc.returncode == 128 + getattr(signal, sig), (proc.returncode, proc.stderr[-2000:])
    assert time.monotonic() - t0 < 30
    assert "did not finish within 0.5 s" in proc.stderr and '"<string>", line 9 in <module>' in proc.stderr  # the sleep


class Listener:
    """A node of the test in its own context, spun in a thread: the sim's rewards, the actions and the
    episode events of one namespace, and the sim's /diagnostics values."""

    def __init__(self, domain_id: int, ns: str):
        import threading

        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from cogol_ros.deploy.contract import parse_episode_event
        from msgs_doc.ros import msg_type, qos
        from node_runtime.messages import stamp_ns

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("e2e_listener", namespace=ns, context=self.ctx)
        self.rewards, self.actions, self.events, self.sim_status = [], [], [], {}
        n = self.node
        # a reader history longer than any episode here: the tests count every reward and action, and a listener
        # thread that falls behind the sim must queue them, not overwrite them (keep-all readers lost more:
        # 150-180 of 1500 in one CI run, perhaps Fast DDS's default sample limit for them)
        n.create_subscription(msg_type("reward"), "reward", lambda m: self.rewards.append(stamp_ns(m.header)),
                              deep(qos("reward")))
        n.create_subscription(msg_type("action"), "action", lambda m: self.actions.append(
            (stamp_ns(m.header), m.header.frame_id)), deep(qos("action")))
        n.create_subscription(msg_type("episode"), "episode", lambda m: self.events.append(parse_episode_event(m.data)),
                              qos("episode"))
        n.create_subscription(msg_type("/diagnostics"), "/diagnostics", lambda m: self.sim_status.update(
            {kv.key: kv.value for s in m.status if s.name == f"{ns}/sim_node: sim" for kv in s.values}),
            qos("/diagnostics"))
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(n)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy

        self._stop = True
        self.thread.join(timeout=5)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def deep(profile, depth: int = 5000):
    """`profile` with a reader history of `depth` messages."""
    profile.depth = max(profile.depth, depth)
    return profile


def drain(count, quiet: float = 1.0, timeout: float = 30.0) -> None:
    """Wait until `count()` has not changed for `quiet` s (a listener's queue is empty: nothing more is coming)."""
    import time

    deadline, last, since = time.monotonic() + timeout, count(), time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - since < quiet:
        time.sleep(0.05)
        now = count()
        if now != last:
            last, since = now, time.monotonic()


def wait(cond, timeout: float, what: str, procs=None) -> None:
    import time

    deadline = time.monotonic() + timeout
    while not cond():
        if procs:
            dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None and p.returncode != 0}
            assert not dead, f"exited while waiting for {what}: {dead}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("victim", ["belief_node", "policy_node", "situation_feed"])
def test_a_node_killed_and_restarted_mid_episode_the_episode_goes_on_and_counts_are_true(checkpoint, victim):
    """kill -9 of the belief, policy or feed node in the middle of a lockstep episode, then the same
    command again: the episode runs to its end, and its end event counts every safe action by who produced
    it: the policy's (marked '|safe:' on the action topic) and the sim's (steps no action answered)."""
    import signal
    import subprocess

    dom, ns, length = domain(), f"/e2e_kill_{victim}", 1500  # long enough to outlast discovery and a restart
    cfg = StackConfig(checkpoint, z=[3.0], seed=2, episodes=1, feed="process", namespace=ns, domain_id=dom,
                      env_kwargs={"episode_length": length}, action_timeout=3.0, input_timeout=0.3,
                      # this test's listener, declared: the sim waits for it before step 1 and the policy before
                      # its first action, so it hears the whole episode (undeclared, one CI run's listener matched
                      # the sim's reward writer 48 steps late and heard 1452 of 1500 rewards)
                      listeners={"reward": 1, "action": 1, "episode": 1})
    argv = dict(plan(cfg))
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    listen = Listener(dom, ns)
    procs = {}
    try:
        procs = {name: subprocess.Popen(a, env=env) for name, a in argv.items()}
        # the listener has matched the policy's action publisher (its history then brings every earlier action):
        # a publisher killed before that takes its unheard actions with it
        wait(lambda: len(listen.rewards) >= 20 and len(listen.actions) >= 20, 120, "the first steps", procs)
        procs[victim].send_signal(signal.SIGKILL)
        procs[victim].wait(timeout=10)
        killed_at = len(listen.rewards)
        procs[victim] = subprocess.Popen(argv[victim], env=env)
        wait(lambda: any(e["event"] == "end" for e in listen.events), 240, "the end of the episode", procs)
        wait(lambda: procs["sim_node"].poll() is not None, 30, "the sim to exit")
        assert procs["sim_node"].returncode == 0
        # the end event can overtake this listener's own backlog of rewards and actions (its readers are separate
        # topics): let it drain before counting
        drain(lambda: (len(set(listen.rewards)), len(listen.actions)))
    finally:
        stop_processes(procs)
        listen.close()
    end = next(e for e in listen.events if e["event"] == "end")
    heard = set(listen.rewards)
    unrewarded = sorted({s for s, _ in listen.actions} - heard)  # the steps answered whose reward never came here
    assert end["steps"] == length and len(heard) == length and killed_at < length, (
        len(heard), len(unrewarded), unrewarded[-5:], max(heard, default=0), listen.sim_status)
    by = end["safe_actions_by"]
    assert end["safe_actions"] == by["sim"] + by["policy"]
    tag = end["episode"]
    stamps = set(listen.rewards)
    answered = {s for s, f in listen.actions if s in stamps and f.split("|")[0] == tag}
    marked = {s for s, f in listen.actions if s in stamps and f == f"{tag}|safe:timeout"}
    # an action that came after the sim gave up on its step is refused as stale (counted on /diagnostics):
    # that step is the sim's safe action; every other answered step applied the action that answered it
    late = int(listen.sim_status.get("rejected_action_stale", 0))
    # the policy killed by SIGKILL may have delivered its last action to the sim and not yet to this listener
    # (a lockstep policy has one action in flight): that one step is applied but unheard here
    unheard = length - len(answered)
    lost = 1 if victim == "policy_node" else 0
    why = (by, len(answered), len(marked), late, listen.sim_status)  # the sim's counters say what it refused and why
    assert unheard + late - lost <= by["sim"] <= unheard + late, why
    assert len(marked) - late <= by["policy"] <= len(marked), why
    if victim == "belief_node":  # while it was away the policy answered with marked safe actions
        assert by["policy"] > 0
    if victim == "policy_node":  # the step in flight was answered by a safe action: the sim's after its timeout,
        assert end["safe_actions"] > 0  # or the restarted policy's (that state came in its history, timed out)
        assert (np.diff(sorted(stamps)) * 1e-9).max() > 0.5  # the sim waited meanwhile
    if victim == "situation_feed":  # the sim waited for the feed's next value (or held the last one, a gap)
        gaps = np.diff(sorted(stamps)) * 1e-9
        assert gaps.max() > 0.5 or int(listen.sim_status.get("feed_gaps", 0)) > 0, gaps.max()


@pytest.mark.timeout(180)
def test_cogol_up_takes_a_namespace_without_its_slash(situational, tmp_path):
    """`cogol up --namespace hd` once crashed the recorder with a raw RCLError: now "hd" is "/hd" for every
    node, and the run and its bag are whole."""
    from cogol_ros.deploy.bag import bag_topics

    ns = f"hd_{os.getpid()}"
    bag = tmp_path / "bag"
    result = up(StackConfig(situational, z=[1.5], episodes=1, record=str(bag), namespace=ns, domain_id=domain(),
                            env_kwargs={"episode_length": 30}, **PATIENT), log=print, timeout=150)
    assert result["exit_codes"] == {"recorder": 0, "policy_node": 0, "sim_node": 0}
    assert {t: n for t, (_, n) in bag_topics(bag).items()} == {
        f"/{ns}/{t}": 30 for t in ("state", "situation", "action", "reward")} | {f"/{ns}/episode": 2}
