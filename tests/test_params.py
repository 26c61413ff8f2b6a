"""Node parameters through the parameter services from an rclpy client (`<node>/describe_parameters`,
`<node>/set_parameters`: what `ros2 param describe/set` calls): described from the config dataclasses,
read-only ones refused, settable ones checked, applied at their stated point and logged."""
import json
import os
import random
import time

import numpy as np
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter

from helpers import spin_until
from cogol_ros.deploy.contract import parse_episode_event
from msgs_doc.ros import msg_type, qos
from node_runtime.messages import header
from policy_node.policy_node import PolicyNode
from sim_node.sim_node import SimNode

DOMAIN = random.SystemRandom().randint(1, 101)
pytestmark = pytest.mark.timeout(90)


class ParamClient(Node):
    """`ros2 param` in a node: describe and set the parameters of another node by its services."""

    def __init__(self, ctx, ns):
        super().__init__("param_client", context=ctx, namespace=ns)
        self.ns = ns

    def _call(self, ex, node, srv, name, request):
        client = self.create_client(srv, f"{self.ns}/{node}/{name}")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(request)
        ex.spin_until_future_complete(future, timeout_sec=10.0)
        assert future.done()
        self.destroy_client(client)
        return future.result()

    def describe(self, ex, node, names):
        res = self._call(ex, node, DescribeParameters, "describe_parameters", DescribeParameters.Request(names=names))
        return {d.name: d for d in res.descriptors}

    def set(self, ex, node, **values):
        msgs = [ParameterMsg(name=k, value=Parameter(k, value=v).get_parameter_value()) for k, v in values.items()]
        return self._call(ex, node, SetParameters, "set_parameters", SetParameters.Request(parameters=msgs)).results


class Responder(Node):
    """Answers every state with a zero action; records the episode events."""

    def __init__(self, ctx, ns):
        super().__init__("responder", context=ctx, namespace=ns)
        self.pub = self.create_publisher(msg_type("action"), "action", qos("action"))
        self.events = []
        self.create_subscription(msg_type("state"), "state", lambda m: self.pub.publish(
            msg_type("action")(header=m.header, name=["robot"], effort=[0.0])), qos("state"))
        self.create_subscription(msg_type("episode"), "episode",
                                 lambda m: self.events.append(parse_episode_event(m.data)), qos("episode"))


def test_sim_parameters_are_described_from_simconfig(ros):
    ctx, ex, add = ros
    ns = f"/par_describe_{os.getpid()}"
    add(SimNode(context=ctx, namespace=ns))
    cli = add(ParamClient(ctx, ns))
    d = cli.describe(ex, "sim_node", ["z", "env", "action_timeout", "queue_size", "start_timeout", "wait_for"])
    assert d["z"].description.startswith("z of every episode")
    assert "takes effect at the next episode" in d["z"].description
    assert not d["z"].read_only and d["env"].read_only and d["queue_size"].read_only and d["wait_for"].read_only
    assert d["env"].description == "Short environment name (cogol_ros.envs.ENVS)."
    assert d["action_timeout"].floating_point_range[0].from_value == pytest.approx(1e-6)
    assert "from the next step" in d["action_timeout"].description
    assert d["queue_size"].integer_range[0].from_value == 1
    assert "waits for ever" in d["start_timeout"].description


def test_read_only_parameters_are_refused_and_settable_ones_checked(ros, capfd):
    ctx, ex, add = ros
    ns = f"/par_set_{os.getpid()}"
    sim = add(SimNode(context=ctx, namespace=ns))
    cli = add(ParamClient(ctx, ns))
    [env] = cli.set(ex, "sim_node", env="cheetah-goal")
    assert not env.successful and "read-only" in env.reason
    [bad] = cli.set(ex, "sim_node", action_timeout=-1.0)
    assert not bad.successful and "action_timeout" in bad.reason
    [short] = cli.set(ex, "sim_node", z=[1.0, 2.0])
    assert not short.successful and "z must be 1 finite values" in short.reason
    assert sim.get_parameter("z").value == [] and sim.get_parameter("action_timeout").value == 0.5
    [ok] = cli.set(ex, "sim_node", action_timeout=2)  # an integer, as `ros2 param set ... 2` sends it
    assert ok.successful and sim.cfg.action_timeout == 2.0
    assert sim.get_parameter("action_timeout").value == 2.0  # taken as the double it is declared as
    assert "parameter action_timeout set to 2.0: takes effect from the next step" in capfd.readouterr().err


@pytest.mark.parametrize("name, value, expected", [
    ("action_timeout", True, "expected 'Type.DOUBLE' got 'Type.BOOL'"),
    ("action_timeout", "abc", "expected 'Type.DOUBLE' got 'Type.STRING'"),
    ("z", [True], "expected 'Type.DOUBLE_ARRAY' got 'Type.BOOL_ARRAY'"),
    ("z", 1.0, "expected 'Type.DOUBLE_ARRAY' got 'Type.DOUBLE'"),
    ("rate", "fast", "expected 'Type.DOUBLE' got 'Type.STRING'"),
    ("z_set", "bogus", "z_set 'bogus' is not a z set of tracking; known: test, ")])
def test_each_parameter_keeps_its_declared_type_and_z_set_names_a_known_set(ros, name, value, expected):
    """`ros2 param set` with another type (or an unknown z set, while z is set too) is refused with what is
    expected; the parameter and the node's config keep their values and types."""
    ctx, ex, add = ros
    ns = f"/par_types_{os.getpid()}"
    sim = add(SimNode(context=ctx, namespace=ns, parameter_overrides=[Parameter("z", value=[3.0])]))
    cli = add(ParamClient(ctx, ns))
    before = {n: sim.get_parameter(n).value for n in ("z", "z_set", "action_timeout", "rate")}
    [res] = cli.set(ex, "sim_node", **{name: value})
    assert not res.successful and expected in res.reason, res.reason
    assert {n: sim.get_parameter(n).value for n in before} == before
    d = cli.describe(ex, "sim_node", ["z", "action_timeout", "z_set", "episodes", "env_kwargs"])
    assert {k: v.type for k, v in d.items()} == {"z": 8, "action_timeout": 3, "z_set": 4, "episodes": 2,
                                                 "env_kwargs": 4}  # double[], double, string, integer, string
    assert not any(v.dynamic_typing for v in d.values())


def test_lossless_spellings_are_taken_as_the_declared_type(ros, capfd):
    """Integers for doubles, on the command line (`rate:=50`, `z:=[3]`) and at runtime; an empty list of any type
    clears z (`ros2 param set ... z "[]"` sends a bool array); the log shows z as numbers."""
    ctx, ex, add = ros
    ns = f"/par_lossless_{os.getpid()}"
    sim = add(SimNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("rate", value=50), Parameter("z", value=[3])]))
    assert sim.get_parameter("rate").value == 50.0 and sim.get_parameter("z").value == [3.0]
    assert sim.cfg.rate == 50.0 and sim.cfg.z == (3.0,)
    cli = add(ParamClient(ctx, ns))
    [ok] = cli.set(ex, "sim_node", z=[1])
    assert ok.successful and list(sim.get_parameter("z").value) == [1.0] and sim.cfg.z == (1.0,)
    msgs = [ParameterMsg(name="z", value=ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY, bool_array_value=[]))]
    [cleared] = cli._call(ex, "sim_node", SetParameters, "set_parameters", SetParameters.Request(parameters=msgs)).results
    assert cleared.successful and list(sim.get_parameter("z").value) == [] and sim.cfg.z == ()
    err = capfd.readouterr().err
    assert "parameter z set to [1.0]: takes effect at the next episode" in err and "array(" not in err, err


@pytest.mark.parametrize("arg, words", [("action_timeout:=abc", "parameter action_timeout is a number, got 'abc'"),
                                        ("z:=3.0", "parameter z is a list of numbers such as [3.0], got 3.0"),
                                        ("episodes:=true", "parameter episodes is an integer, got True"),
                                        ("z_set:=bogus", "z_set 'bogus' is not a z set of tracking"),
                                        ("env_kwargs:={bad", "the command line's ROS arguments"),
                                        ("env_kwargs:='{\"bogus\": 1}'",
                                         "tracking: unknown env kwarg(s) bogus; valid: z, z_set, autoreset")])
def test_a_wrong_value_on_the_command_line_is_one_fatal_line(arg, words):
    """The sim process started with a bad -p: exit code 2 and one FATAL line in parameter terms, no traceback."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "sim_node.sim_node", "--ros-args", "-p", arg],
                          env=dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN)), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.count("[FATAL]") == 1, proc.stderr
    assert words in proc.stderr, proc.stderr


def test_z_set_while_the_sim_runs_applies_from_the_next_episode(ros):
    ctx, ex, add = ros
    ns = f"/par_z_{os.getpid()}"
    resp = add(Responder(ctx, ns))
    add(SimNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("z", value=[3.0]), Parameter("episodes", value=3),
        Parameter("env_kwargs", value=json.dumps({"episode_length": 60}))]))
    cli = add(ParamClient(ctx, ns))
    assert spin_until(ex, lambda: resp.events, 20.0)
    [ok] = cli.set(ex, "sim_node", z=[1.0])
    assert ok.successful
    assert spin_until(ex, lambda: len(resp.events) >= 6, 30.0), resp.events
    begins = [e for e in resp.events if e["event"] == "begin"]
    assert begins[0]["z"] == [3.0] and begins[-1]["z"] == [1.0]  # the episode running at the set kept its z
    first_new = next(i for i, e in enumerate(begins) if e["z"] == [1.0])
    assert all(e["z"] == [1.0] for e in begins[first_new:])


def test_policy_input_timeout_set_at_runtime_takes_effect(ros, checkpoint):
    ctx, ex, add = ros
    ns = f"/par_policy_{os.getpid()}"
    add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=[Parameter("agent", value=checkpoint)]))
    cli = add(ParamClient(ctx, ns))
    d = cli.describe(ex, "policy_node", ["input_timeout", "max_pending", "agent", "autostart"])
    assert not d["input_timeout"].read_only and d["max_pending"].read_only and d["autostart"].read_only
    assert "at the next configure" in d["agent"].description
    [ro] = cli.set(ex, "policy_node", max_pending=4)
    assert not ro.successful and "read-only" in ro.reason
    [bad] = cli.set(ex, "policy_node", input_timeout=0.0)
    assert not bad.successful and "input_timeout" in bad.reason
    [typed] = cli.set(ex, "policy_node", input_timeout=True)  # `ros2 param set ... input_timeout true`
    assert not typed.successful and "expected 'Type.DOUBLE' got 'Type.BOOL'" in typed.reason
    [ok] = cli.set(ex, "policy_node", input_timeout=1.5)
    assert ok.successful
    drv = add(Node("driver", context=ctx, namespace=ns))
    pubs = {t: drv.create_publisher(msg_type(t), t, qos(t)) for t in ("state", "situation", "belief")}
    actions = []
    drv.create_subscription(msg_type("action"), "action",
                            lambda m: actions.append((m.header.frame_id, time.monotonic())), qos("action"))
    assert spin_until(ex, lambda: pubs["state"].get_subscription_count() > 0, 15.0)
    spin_until(ex, lambda: False, 0.3)
    sent = time.monotonic()
    pubs["situation"].publish(msg_type("situation")(header=header(10**9, "ep0"), name=["target_cos", "target_sin"],
                                                    position=[1.0, 0.0]))
    pubs["state"].publish(msg_type("state")(header=header(10**9, "ep0"), name=["robot"], position=[0.0],
                                            velocity=[0.0]))
    assert spin_until(ex, lambda: actions, 10.0)
    assert actions[0][0] == "ep0|safe:timeout" and actions[0][1] - sent >= 1.5  # the new timeout, not 0.25 s


def test_a_realtime_rate_set_while_running_changes_the_step_period(ros):
    ctx, ex, add = ros
    ns = f"/par_rate_{os.getpid()}"
    resp = add(Responder(ctx, ns))
    stamps = []
    resp.create_subscription(msg_type("reward"), "reward", lambda m: stamps.append(
        (m.header.frame_id, m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)), qos("reward"))
    add(SimNode(context=ctx, namespace=ns, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("rate", value=20.0), Parameter("episodes", value=1),
        Parameter("env_kwargs", value=json.dumps({"episode_length": 80}))]))
    cli = add(ParamClient(ctx, ns))
    assert spin_until(ex, lambda: len(stamps) >= 10, 20.0)
    [ok] = cli.set(ex, "sim_node", rate=100)
    assert ok.successful
    n = len(stamps)
    assert spin_until(ex, lambda: len(stamps) >= 80, 20.0)
    before, after = np.diff([t for _, t in stamps[:n]]), np.diff([t for _, t in stamps[n + 2:]])
    assert np.median(before) == pytest.approx(0.05, rel=0.2) and np.median(after) == pytest.approx(0.01, rel=0.3)
