"""The belief and policy nodes as managed (lifecycle) nodes, driven through their lifecycle services from an
rclpy client (`<node>/get_state`, `<node>/change_state`: what `ros2 lifecycle get/set` calls)."""
import os
import random

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from rclpy.parameter import Parameter

from helpers import spin_until
from msgs_doc.ros import msg_type, qos
from policy_node.belief_node import BeliefNode
from policy_node.policy_node import PolicyNode

DOMAIN = random.SystemRandom().randint(1, 101)
pytestmark = pytest.mark.timeout(90)


class Manager(Node):
    """What `ros2 lifecycle get/set` does: calls a node's lifecycle services."""

    def __init__(self, ctx, ns):
        super().__init__("manager", context=ctx, namespace=ns)
        self.ns = ns

    def call(self, ex, node: str, srv, request):
        """One service call. A GetState, which changes nothing, is sent again when unanswered: a request sent
        right after `wait_for_service` can be lost while DDS still matches the server's reply writer to this
        client (seen once in CI, on a fresh node process beside loaded cores). A ChangeState is sent once."""
        client = self.create_client(srv, f"{self.ns}/{node}/{'get_state' if srv is GetState else 'change_state'}")
        assert client.wait_for_service(timeout_sec=30.0)
        for _ in range(3 if srv is GetState else 1):
            future = client.call_async(request)
            ex.spin_until_future_complete(future, timeout_sec=10.0)
            if future.done():
                break
        assert future.done(), f"{node}: no answer"
        self.destroy_client(client)
        return future.result()

    def state(self, ex, node: str) -> str:
        return self.call(ex, node, GetState, GetState.Request()).current_state.label

    def change(self, ex, node: str, transition: int) -> bool:
        return self.call(ex, node, ChangeState, ChangeState.Request(transition=Transition(id=transition))).success

    def topics(self, node: str) -> tuple[set[str], set[str]]:
        """(published, subscribed) topics of `node` as the graph shows them, without every node's own."""
        own = ("/diagnostics", "/rosout", "/parameter_events")
        pubs = {t for t, _ in self.get_publisher_names_and_types_by_node(node, self.ns)
                if t not in own and not t.endswith("/transition_event")}
        subs = {t for t, _ in self.get_subscriber_names_and_types_by_node(node, self.ns) if t not in own}
        return pubs, subs


def test_a_policy_node_goes_through_its_lifecycle_by_the_services(ros, checkpoint, capfd):
    ctx, ex, add = ros
    ns = f"/lc_policy_{os.getpid()}"
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("agent", value=checkpoint), Parameter("autostart", value=False)]))
    mgr = add(Manager(ctx, ns))
    # a sim's situation and a belief publisher are there: only the lifecycle decides what the node shows
    feeder = add(Node("feeder", context=ctx, namespace=ns))
    for t in ("situation", "belief"):
        feeder.create_publisher(msg_type(t), t, qos(t))
    assert mgr.state(ex, "policy_node") == "unconfigured"
    assert mgr.topics("policy_node") == (set(), set())
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_CONFIGURE)
    assert mgr.state(ex, "policy_node") == "inactive" and pn.policy is not None
    assert mgr.topics("policy_node") == (set(), set())  # configured, not active: nothing a sim counts on
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_ACTIVATE)
    assert mgr.state(ex, "policy_node") == "active"
    active = ({f"{ns}/action", f"{ns}/action_cmd"},  # and the sim's episode events: its env and names are checked
              {f"{ns}/situation", f"{ns}/belief", f"{ns}/state", f"{ns}/episode"})
    assert spin_until(ex, lambda: mgr.topics("policy_node") == active), mgr.topics("policy_node")
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_DEACTIVATE)
    assert spin_until(ex, lambda: mgr.topics("policy_node") == (set(), set())), mgr.topics("policy_node")
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_CLEANUP)
    assert mgr.state(ex, "policy_node") == "unconfigured" and pn.policy is None
    # a configure that cannot load is refused and leaves the node unconfigured, alive
    pn.set_parameters([Parameter("agent", value="/nonexistent.safetensors")])
    assert not mgr.change(ex, "policy_node", Transition.TRANSITION_CONFIGURE)
    assert mgr.state(ex, "policy_node") == "unconfigured" and "nonexistent" in pn.configure_error
    pn.set_parameters([Parameter("agent", value=checkpoint)])  # a checkpoint change applies at configure
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_CONFIGURE)
    assert mgr.change(ex, "policy_node", Transition.TRANSITION_INACTIVE_SHUTDOWN)
    assert mgr.state(ex, "policy_node") == "finalized"
    # every transition is logged, at INFO; the failed configure once, as an error with its reason
    err = capfd.readouterr().err
    logged = [line.split("]: ", 1)[1] for line in err.splitlines() if "policy_node]: " in line and ": now " in line]
    assert logged == ["configure: now inactive", "activate: now active", "deactivate: now inactive",
                      "cleanup: now unconfigured", "configure: now inactive", "shutdown: now finalized"], err
    assert err.count("configure failed: ") == 1 and "[WARN]" not in err, err


def test_nodes_started_with_nothing_else_come_up_active(ros, checkpoint):
    ctx, ex, add = ros
    ns = f"/lc_auto_{os.getpid()}"
    add(BeliefNode(context=ctx, namespace=ns, parameter_overrides=[Parameter("agent", value=checkpoint)]))
    add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=[Parameter("agent", value=checkpoint)]))
    mgr = add(Manager(ctx, ns))
    assert mgr.state(ex, "belief_node") == "active" and mgr.state(ex, "policy_node") == "active"
    # active and waiting for a sim: subscribed to the situation, nothing advertised before a publisher is there
    assert spin_until(ex, lambda: mgr.topics("belief_node")[1] == {f"{ns}/situation", f"{ns}/episode"})
    assert mgr.topics("belief_node")[0] == set()
    sim = add(Node("sim", context=ctx, namespace=ns))
    sim.create_publisher(msg_type("situation"), "situation", qos("situation"))
    assert spin_until(ex, lambda: mgr.topics("belief_node")[0] == {f"{ns}/belief"}), mgr.topics("belief_node")
    assert spin_until(ex, lambda: f"{ns}/state" in mgr.topics("policy_node")[1]), mgr.topics("policy_node")
    # deactivating the belief node takes its belief off the graph; activating brings it back
    assert mgr.change(ex, "belief_node", Transition.TRANSITION_DEACTIVATE)
    assert spin_until(ex, lambda: mgr.topics("belief_node") == (set(), set()))
    assert mgr.change(ex, "belief_node", Transition.TRANSITION_ACTIVATE)
    assert spin_until(ex, lambda: mgr.topics("belief_node") == ({f"{ns}/belief"}, {f"{ns}/situation", f"{ns}/episode"}))


def test_ros2_lifecycle_set_on_a_node_process(ros, checkpoint):
    """The installed executable (`ros2 run policy_node policy_node`), on the executor the nodes spin on,
    with autostart:=false: configured and activated through its services, then stopped with SIGINT."""
    import signal
    import subprocess

    from cogol_bringup.stack import executable

    ctx, ex, add = ros
    ns = f"/lc_proc_{os.getpid()}"
    mgr = add(Manager(ctx, ns))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    proc = subprocess.Popen(executable("policy_node", "policy_node") + [
        "--ros-args", "-r", f"__ns:={ns}", "-p", f"agent:={checkpoint}", "-p", "autostart:=false"],
        env=env, stderr=subprocess.PIPE, text=True)
    try:
        assert mgr.state(ex, "policy_node") == "unconfigured"
        assert mgr.change(ex, "policy_node", Transition.TRANSITION_CONFIGURE)
        assert mgr.change(ex, "policy_node", Transition.TRANSITION_ACTIVATE)
        assert mgr.state(ex, "policy_node") == "active"
        assert spin_until(ex, lambda: {f"{ns}/situation", f"{ns}/belief"} <= mgr.topics("policy_node")[1])
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "Traceback" not in err, err[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
