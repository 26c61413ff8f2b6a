"""Two hosts: the sim (and a recorder) in one network namespace, belief + policy in another, joined by a veth
pair: DDS finds the other side over that link only (its own addresses, multicast routed onto it, shared
memory off), and a lockstep episode across it returns exactly the offline evaluation.

Skipped, with the reason, where network namespaces cannot be made (not root, no `ip`). docs/deploy.md says
how to run the stack across real machines."""
import json
import os
import random
import shutil
import signal
import subprocess

import pytest

from helpers import stop_processes
from cogol_ros.deploy.bag import iter_messages
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.policy import Policy
from cogol_bringup.stack import StackConfig, plan


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check)


def _can_make_namespaces() -> str | None:
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"cogol_probe_{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


REASON = _can_make_namespaces()
pytestmark = [pytest.mark.skipif(REASON is not None, reason=str(REASON)), pytest.mark.timeout(240)]


@pytest.fixture
def hosts():
    """Two namespaces ("hosts") joined by a veth pair: a 10.<x>.<y>.1/24, b .2; lo up in each; multicast
    routed onto the link (DDS discovery's default); the names, addresses and veth ends."""
    tag = f"{os.getpid() % 10000}"
    x, y = random.randint(100, 250), random.randint(1, 250)
    a, b, va, vb = f"cogol_a{tag}", f"cogol_b{tag}", f"cva{tag}", f"cvb{tag}"
    made = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", va, "type", "veth", "peer", "name", vb)
        _ip("link", "set", va, "netns", a)
        _ip("link", "set", vb, "netns", b)
        for ns, dev, host in ((a, va, 1), (b, vb, 2)):
            _ip("-n", ns, "addr", "add", f"10.{x}.{y}.{host}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        yield {"a": a, "b": b, "va": va, "vb": vb, "addr_a": f"10.{x}.{y}.1", "addr_b": f"10.{x}.{y}.2"}
    finally:
        for ns in made:
            _ip("netns", "del", ns, check=False)  # takes the veth pair with it


def link_bytes(ns: str, dev: str) -> int:
    stats = json.loads(_ip("-n", ns, "-s", "-j", "link", "show", dev).stdout)[0]["stats64"]
    return int(stats["rx"]["bytes"]) + int(stats["tx"]["bytes"])


def test_a_lockstep_episode_across_two_hosts_equals_offline(hosts, checkpoint, tmp_path):
    bag, length = tmp_path / "bag", 100
    cfg = StackConfig(checkpoint, z=[3.0], seed=5, episodes=1, record=str(bag), namespace="/two_hosts",
                      env_kwargs={"episode_length": length}, action_timeout=10.0, input_timeout=5.0)
    argv = dict(plan(cfg))
    where = {"sim_node": hosts["a"], "recorder": hosts["a"], "belief_node": hosts["b"], "policy_node": hosts["b"]}
    assert set(argv) == set(where)
    env = dict(os.environ, ROS_DOMAIN_ID="7", ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4")  # no shared memory: every message crosses the link
    before = link_bytes(hosts["a"], hosts["va"])
    logs = {n: tmp_path / f"{n}.log" for n in argv}
    procs = {}
    try:
        for name in ("belief_node", "policy_node", "recorder", "sim_node"):
            procs[name] = subprocess.Popen(["ip", "netns", "exec", where[name], *argv[name]], env=env,
                                           stderr=logs[name].open("w"), stdout=subprocess.DEVNULL)
        try:
            assert procs["sim_node"].wait(timeout=180) == 0, logs["sim_node"].read_text()[-2000:]
        except subprocess.TimeoutExpired:
            raise AssertionError(" | ".join(f"{n}: {logs[n].read_text()[-600:]}" for n in argv)) from None
        procs["recorder"].send_signal(signal.SIGINT)
        assert procs["recorder"].wait(timeout=30) == 0
    finally:
        stop_processes(procs)
    crossed = link_bytes(hosts["a"], hosts["va"]) - before
    end = [json.loads(m.msg.data) for m in iter_messages(bag, ["episode"])][-1]
    offline = evaluate_policy(Policy.load(checkpoint), "tracking", [[3.0]], episodes=1, seed=5,
                              env_kwargs={"episode_length": length})
    assert end["event"] == "end" and end["steps"] == length and end["safe_actions"] == 0, (end["safe_actions_by"], end["return"])
    assert end["return"] == pytest.approx(offline["per_z"][0]["mean"], abs=1e-9)
    # 100 states, situations, beliefs and actions crossed the link (a JointState is > 100 bytes on the wire)
    assert crossed > 4 * length * 100, crossed
    beliefs = list(iter_messages(bag, ["belief"]))
    assert len(beliefs) == length  # recorded in host a, computed in host b
