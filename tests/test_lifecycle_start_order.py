"""Any start order of the node processes (what `ros2 run` in a user's shells does) gives a first episode
without safe actions and a bag with every message: the sim waits for an active policy and its listeners,
the recorder for the agent's outputs; nothing waits a fixed time."""
import json
import os
import random
import signal
import subprocess
import time

import pytest

from helpers import stop_processes
from cogol_ros.deploy.bag import bag_topics, iter_messages
from cogol_bringup.stack import StackConfig, plan

LENGTH = 60


def node_names(domain_id: int) -> set[str]:
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node("order_watch", context=ctx)
    try:
        time.sleep(0.3)
        return set(node.get_node_names())
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("order", [["sim_node", "recorder", "policy_node", "belief_node"],
                                   ["belief_node", "policy_node", "sim_node", "recorder"],
                                   ["recorder", "belief_node", "policy_node", "sim_node"]],
                         ids=["sim_first", "recorder_last", "sim_last"])
def test_any_start_order_gives_a_clean_first_episode_and_a_whole_bag(checkpoint, tmp_path, order):
    dom = random.Random(os.getpid() + int.from_bytes(os.urandom(2), "little")).randint(1, 100)
    bag = tmp_path / "bag"
    cfg = StackConfig(checkpoint, z=[3.0], seed=1, episodes=1, record=str(bag), namespace=f"/order_{order[0]}",
                      domain_id=dom, env_kwargs={"episode_length": LENGTH}, action_timeout=10.0, input_timeout=5.0)
    argv = dict(plan(cfg))
    assert sorted(argv) == sorted(order)
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    procs, logs = {}, {name: tmp_path / f"{name}.log" for name in order}
    try:
        for name in order:  # each one up (on the graph) before the next starts: the slowest case for each
            procs[name] = subprocess.Popen(argv[name], env=env, stderr=logs[name].open("w"))
            deadline = time.monotonic() + 90
            while name not in node_names(dom):
                if procs[name].poll() is not None:  # only the sim may be done already: it was the last one needed
                    assert name == "sim_node" and procs[name].returncode == 0, logs[name].read_text()[-2000:]
                    break
                assert time.monotonic() < deadline, f"{name} did not come up"
        try:
            procs["sim_node"].wait(timeout=120)
        except subprocess.TimeoutExpired:
            raise AssertionError("the sim did not finish: " + " | ".join(
                f"{n}: {logs[n].read_text()[-800:]}" for n in order)) from None
        assert procs["sim_node"].returncode == 0
        procs["recorder"].send_signal(signal.SIGINT)
        assert procs["recorder"].wait(timeout=30) == 0
    finally:
        stop_processes(procs)
    counts = {t.rsplit("/", 1)[-1]: n for t, (_, n) in bag_topics(bag).items()}
    assert counts == {"state": LENGTH, "situation": LENGTH, "belief": LENGTH, "action": LENGTH, "reward": LENGTH,
                      "episode": 2}
    end = [json.loads(m.msg.data) for m in iter_messages(bag, ["episode"])][-1]
    assert end["event"] == "end" and end["steps"] == LENGTH
    assert end["safe_actions"] == 0 and end["safe_actions_by"] == {"sim": 0, "policy": 0}
