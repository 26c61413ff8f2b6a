"""The belief and policy nodes over real rclpy and DDS, fed by a driver node with known stamps.

The references are `Policy.update_belief` and `Policy.act_from` of a second copy of the same checkpoint
on the same inputs. Each test has a fresh Context and namespace; the module a random ROS domain.
"""
import math
import os
import random
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.parameter import Parameter

from cogol_ros.deploy.contract import belief_names, layout
from cogol_ros.learn.policy import Policy
from cogol_ros.learn.sac import SACConfig
from cogol_ros.learn.trainer import TrainConfig, Trainer
from msgs_doc.ros import msg_type, qos
from node_runtime.messages import header, stamp_ns
from policy_node.belief_node import BeliefNode
from policy_node.policy_node import PolicyNode

DOMAIN = random.SystemRandom().randint(1, 101)
LAYOUT = layout("tracking")
SITUATION = list(LAYOUT.situation_names)
NAN = float("nan")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """A tiny COGOL checkpoint (with a belief), a tiny situational one (without) and an oracle one (told z)."""
    out = {}
    for algo, kw in (("cogol", dict(total_steps=800, vae_pretrain_steps=20, vae_updates_per_episode=5,
                                    num_offline_per_z=4)), ("situational", dict(total_steps=300)),
                     ("oracle", dict(total_steps=300))):
        cfg = TrainConfig(env="tracking", algo=algo, num_envs=2, learning_starts=200,
                          sac=SACConfig(hidden=(32, 32), batch_size=32), **kw)
        out[algo] = str(Trainer(cfg, tmp_path_factory.mktemp(algo)).run(progress=False, tensorboard=False))
    return out


class Driver(Node):
    """Publishes states, situations and beliefs; records beliefs, actions, commands and diagnostics."""

    def __init__(self, ctx, ns: str):
        super().__init__("driver", context=ctx, namespace=ns)
        self.pubs = {t: self.create_publisher(msg_type(t), t, qos(t)) for t in ("state", "situation", "belief")}
        self.beliefs, self.actions, self.cmds, self.diags = {}, [], [], []
        self.create_subscription(msg_type("belief"), "belief", lambda m: self.beliefs.setdefault(
            stamp_ns(m.header), (m.header.frame_id, list(m.name), np.array(m.position))), qos("belief"))
        self.create_subscription(msg_type("action"), "action", lambda m: self.actions.append(
            (stamp_ns(m.header), m.header.frame_id, list(m.name), np.array(m.effort), time.monotonic())), qos("action"))
        self.create_subscription(msg_type("action_cmd"), "action_cmd", lambda m: self.cmds.append(np.array(m.data)),
                                 qos("action_cmd"))
        self.create_subscription(msg_type("/diagnostics"), "/diagnostics", lambda m: self.diags.extend(
            s for s in m.status if s.name.startswith(ns)), qos("/diagnostics"))

    def state(self, stamp, tag, angle, vel, name=("robot",)):
        self.pubs["state"].publish(msg_type("state")(header=header(stamp, tag), name=list(name), position=[angle],
                                                     velocity=[vel]))

    def situation(self, stamp, tag, values, names=SITUATION):
        self.pubs["situation"].publish(msg_type("situation")(header=header(stamp, tag), name=list(names),
                                                             position=[float(v) for v in values]))

    def belief(self, stamp, tag, values):
        self.pubs["belief"].publish(msg_type("belief")(header=header(stamp, tag), name=belief_names(len(values)),
                                                       position=[float(v) for v in values]))

    def status(self, node: str) -> dict[str, str]:
        """The values of the latest /diagnostics status of `node` ("policy" or "belief"), {} before one came."""
        for s in reversed(self.diags):
            if s.hardware_id == node:
                return {kv.key: kv.value for kv in s.values}
        return {}

    def level(self, node: str):
        return next(s.level for s in reversed(self.diags) if s.hardware_id == node)


def advertised(observer: Node, ns: str, node: str) -> set[str]:
    """The topics `node` publishes, as the graph shows them to `observer` (what `ros2 node info` lists),
    without the ones every (lifecycle) node has."""
    return {t for t, _ in observer.get_publisher_names_and_types_by_node(node, ns)
            if t not in ("/diagnostics", "/rosout", "/parameter_events") and not t.endswith("/transition_event")}


def params(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


def spin_until(ex, cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def connect(ex, driver, belief: BeliefNode | None, policy: PolicyNode):
    """Spin until every publisher has found its subscribers (the driver's and the nodes' ends of each topic)."""
    subs = {s.topic_name.rsplit("/", 1)[-1]: s for s in driver.subscriptions}
    policy_belief = [s for s in policy.subscriptions if s.topic_name.endswith("/belief")]

    def ready():
        ok = driver.pubs["state"].get_subscription_count() >= 1
        ok &= driver.pubs["situation"].get_subscription_count() >= (2 if belief else 1)
        ok &= subs["action"].get_publisher_count() >= 1 and subs["action_cmd"].get_publisher_count() >= 1
        if belief is not None:  # the driver's belief publisher and the belief node's
            return ok and subs["belief"].get_publisher_count() >= 2 and policy_belief[0].get_publisher_count() >= 2
        return ok and (not policy_belief or driver.pubs["belief"].get_subscription_count() >= 1)
    assert spin_until(ex, ready, 10.0), "nodes did not discover each other"


def step_inputs(rng, n):
    """n (angle, velocity, situation) triples of a tracking run."""
    return [(rng.uniform(-math.pi, math.pi), rng.normal(), (math.cos(a), math.sin(a)))
            for a in rng.uniform(-math.pi, math.pi, n)]


def reference_state(angle, vel):
    """s_t as the policy node decodes the state message."""
    return LAYOUT.joint_to_state(["robot"], [angle], [vel])


@pytest.mark.timeout(60)
def test_belief_and_action_equal_the_policy_on_the_same_inputs(ros, checkpoints):
    ctx, ex, add = ros
    ns = f"/pn_exact_{os.getpid()}"
    bn = add(BeliefNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"])))
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"],
                                                                              input_timeout=5.0)))
    drv = add(Driver(ctx, ns))
    connect(ex, drv, bn, pn)
    rng = np.random.default_rng(3)
    episodes = [("ep0", 5_000_000_000, step_inputs(rng, 5)), ("ep1", 1_000_000_000, step_inputs(rng, 4))]
    for tag, t0, steps in episodes:  # ep1's stamps are lower: a new episode starts afresh
        for t, (angle, vel, c) in enumerate(steps):
            stamp, n = t0 + 20_000_000 * t, len(drv.actions)
            if t % 2:  # either part may come first
                drv.state(stamp, tag, angle, vel)
                drv.situation(stamp, tag, c)
            else:
                drv.situation(stamp, tag, c)
                drv.state(stamp, tag, angle, vel)
            assert spin_until(ex, lambda: len(drv.actions) > n and len(drv.cmds) > n), f"no action for {tag} step {t}"

    ref, unreset = Policy.load(checkpoints["cogol"]), Policy.load(checkpoints["cogol"])
    k = 0
    for tag, t0, steps in episodes:
        ref.reset()
        for t, (angle, vel, c) in enumerate(steps):
            stamp = t0 + 20_000_000 * t
            b_tag, b_names, b = drv.beliefs[stamp]
            assert (b_tag, b_names) == (tag, belief_names(ref.belief_dim))
            np.testing.assert_allclose(b, ref.update_belief(c)[0], rtol=0, atol=1e-12)
            continued = unreset.update_belief(c)[0]
            if tag == "ep1" and t == 0:
                assert np.max(np.abs(b - continued)) > 1e-4, "the test cannot tell a reset from none"
            a_stamp, a_tag, a_names, effort, _ = drv.actions[k]
            assert (a_stamp, a_tag, a_names) == (stamp, tag, ["robot"])
            expected = ref.act_from(reference_state(angle, vel), c, b)[0]
            np.testing.assert_allclose(effort, expected, rtol=0, atol=1e-12)
            np.testing.assert_array_equal(drv.cmds[k], effort)
            k += 1
    assert spin_until(ex, lambda: drv.status("policy").get("pairs_completed") == "9"
                      and drv.status("belief").get("resets") == "2", 3.0), drv.diags[-2:]
    assert not [key for node in ("belief", "policy") for key in drv.status(node)
                if key.startswith(("rejected", "timeouts", "safe_actions"))]
    assert drv.level("policy") == drv.level("belief") == DiagnosticStatus.OK


@pytest.mark.timeout(60)
def test_a_missing_belief_gives_the_safe_action_after_the_timeout(ros, checkpoints):
    ctx, ex, add = ros
    ns = f"/pn_timeout_{os.getpid()}"
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"],
                                                                              input_timeout=0.3)))
    watch = add(Node("watch", context=ctx, namespace=ns))
    spin_until(ex, lambda: False, 0.3)  # no input publishers yet: the policy does not show itself to a sim
    assert advertised(watch, ns, "policy_node") == set()
    assert {t for t, _ in watch.get_subscriber_names_and_types_by_node("policy_node", ns)} == \
        {f"{ns}/situation", f"{ns}/belief", f"{ns}/episode"}  # episode: the sim's env and names are checked
    drv = add(Driver(ctx, ns))
    connect(ex, drv, None, pn)
    stamp = 7_000_000_000
    sent = time.monotonic()
    drv.situation(stamp, "ep0", (1.0, 0.0))
    drv.state(stamp, "ep0", 0.5, 0.1)
    assert spin_until(ex, lambda: drv.actions)
    a_stamp, a_tag, _, effort, received = drv.actions[0]
    assert (a_stamp, a_tag) == (stamp, "ep0|safe:timeout") and received - sent >= 0.3  # marked: the sim counts it
    np.testing.assert_array_equal(effort, pn.policy.safe_action)

    drv.belief(stamp, "ep0", [0.0, 0.0, 1.0, 1.0])  # too late: rejected, no second action
    assert spin_until(ex, lambda: drv.status("policy").get("rejected_belief_late") == "1", 3.0), drv.diags[-1:]
    b = np.array([0.2, -0.1, 0.5, 0.7])  # the node keeps running: the next complete step is the policy's
    drv.state(stamp + 1, "ep0", 0.4, 0.0)
    drv.situation(stamp + 1, "ep0", (0.0, 1.0))
    drv.belief(stamp + 1, "ep0", b)
    assert spin_until(ex, lambda: len(drv.actions) == 2)
    assert drv.actions[1][0] == stamp + 1
    np.testing.assert_allclose(drv.actions[1][3], pn.policy.act_from(reference_state(0.4, 0.0), (0.0, 1.0), b)[0],
                               rtol=0, atol=1e-12)

    def diagnosed():
        values = {kv.key: kv.value for s in drv.diags if "policy" in s.name for kv in s.values}
        return values.get("timeouts") == "1" and values.get("pairs_completed") == "1" and "latency_p99_ms" in values
    assert spin_until(ex, diagnosed, 3.0), drv.diags
    assert drv.diags[-1].level == DiagnosticStatus.WARN


@pytest.mark.timeout(60)
def test_bad_inputs_are_rejected_counted_and_no_nan_is_ever_published(ros, checkpoints):
    ctx, ex, add = ros
    ns = f"/pn_bad_{os.getpid()}"
    bn = add(BeliefNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"])))
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"],
                                                                              input_timeout=0.3)))
    watch = add(Node("watch", context=ctx, namespace=ns))
    spin_until(ex, lambda: False, 0.3)  # nothing publishes situations yet: neither node shows its output
    assert advertised(watch, ns, "belief_node") == set() and advertised(watch, ns, "policy_node") == set()
    drv = add(Driver(ctx, ns))
    connect(ex, drv, bn, pn)
    tag, s1, s2 = "ep0", 2_000_000_000, 2_020_000_000
    drv.situation(s1, tag, (1.0, 0.0))
    drv.state(s1, tag, 0.0, 0.0)
    assert spin_until(ex, lambda: len(drv.actions) == 1)
    for stamp, values, names in ((s2, (NAN, 0.0), SITUATION), (s2, (1.0, 0.0), ["goal_x", "target_sin"]),
                                 (s2, (), []), (s1, (0.0, 1.0), SITUATION), (s1 - 1, (0.0, 1.0), SITUATION)):
        drv.situation(stamp, tag, values, names)
    for angle, vel, name in ((NAN, 0.0, ["robot"]), (0.0, math.inf, ["robot"]), (0.0, 0.0, ["elbow"])):
        drv.state(s2, tag, angle, vel, name)
    drv.pubs["state"].publish(msg_type("state")(header=header(s2, tag)))  # empty
    kinds = ("nonfinite", "names", "empty", "duplicate", "order")

    def counted():
        bs, ps = drv.status("belief"), drv.status("policy")
        return (all(bs.get(f"rejected_situation_{k}") == "1" for k in kinds)
                and all(ps.get(f"rejected_situation_{k}") == "1" for k in kinds)
                and ps.get("rejected_state_nonfinite") == "2"
                and all(ps.get(f"rejected_state_{k}") == "1" for k in ("names", "empty")))
    assert spin_until(ex, counted, 5.0), (drv.status("belief"), drv.status("policy"))
    assert drv.level("belief") == drv.level("policy") == DiagnosticStatus.WARN

    drv.situation(s2, tag, (0.0, 1.0))  # the nodes keep running and the bad messages left no trace
    drv.state(s2, tag, 1.0, -0.5)
    assert spin_until(ex, lambda: len(drv.actions) == 2)
    ref = Policy.load(checkpoints["cogol"])
    ref.update_belief((1.0, 0.0))
    b2 = ref.update_belief((0.0, 1.0))[0]
    np.testing.assert_allclose(drv.beliefs[s2][2], b2, rtol=0, atol=1e-12)
    assert drv.actions[1][0] == s2
    np.testing.assert_allclose(drv.actions[1][3], ref.act_from(reference_state(1.0, -0.5), (0.0, 1.0), b2)[0],
                               rtol=0, atol=1e-12)

    s3, s4 = s2 + 20_000_000, s2 + 40_000_000
    drv.situation(s3, tag, (1e300, 0.0))  # finite, but not in the encoder's float32: no belief, so a timeout
    drv.state(s3, tag, 0.0, 0.0)
    assert spin_until(ex, lambda: len(drv.actions) == 3)
    assert spin_until(ex, lambda: drv.status("belief").get("rejected_situation_range") == "1"
                      and drv.status("policy").get("timeouts") == "1", 3.0), (drv.status("belief"), drv.status("policy"))
    # a broken actor: the node answers with the safe action, not NaN (`agent.actor`: a Policy that held the agent)
    broken = pn.policy.actor if hasattr(pn.policy, "actor") else pn.policy.agent.actor
    with torch.no_grad():
        for w in broken.parameters():
            w.fill_(NAN)
    drv.situation(s4, tag, (0.0, -1.0))
    drv.state(s4, tag, 0.0, 0.0)
    assert spin_until(ex, lambda: len(drv.actions) == 4)
    assert spin_until(ex, lambda: drv.status("policy").get("safe_actions_nonfinite") == "1", 3.0), drv.status("policy")
    assert [a[0] for a in drv.actions] == [s1, s2, s3, s4]
    assert [a[1] for a in drv.actions] == [tag, tag, f"{tag}|safe:timeout", f"{tag}|safe:nonfinite"]
    for a in drv.actions[2:]:
        np.testing.assert_array_equal(a[3], pn.policy.safe_action)
    assert all(np.all(np.isfinite(a[3])) for a in drv.actions) and all(np.all(np.isfinite(c)) for c in drv.cmds)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["agent", "checkpoint"], ids=["agent", "deprecated-checkpoint"])
def test_a_policy_without_belief_pairs_state_and_situation(ros, checkpoints, capfd, name):
    """`agent:=` a policy checkpoint: the node acts with its policy; the deprecated `checkpoint:=` the same, with one
    warning naming agent."""
    ctx, ex, add = ros
    ns = f"/pn_situational_{name}_{os.getpid()}"
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(**{name: checkpoints["situational"]})))
    warned = capfd.readouterr().err.count(f"parameter checkpoint is deprecated: give -p agent:={checkpoints['situational']}")
    assert warned == (name == "checkpoint") and pn.cfg.agent == checkpoints["situational"]
    drv = add(Driver(ctx, ns))
    connect(ex, drv, None, pn)
    assert sorted(s.topic_name for s in pn.subscriptions) == [f"{ns}/episode", f"{ns}/situation", f"{ns}/state"]
    steps = step_inputs(np.random.default_rng(5), 3)
    for t, (angle, vel, c) in enumerate(steps):
        drv.state(1_000 + t, "ep4", angle, vel)
        drv.situation(1_000 + t, "ep4", c)
        assert spin_until(ex, lambda: len(drv.actions) == t + 1)
    ref = Policy.load(checkpoints["situational"])
    for t, (angle, vel, c) in enumerate(steps):
        assert drv.actions[t][:2] == (1_000 + t, "ep4")
        np.testing.assert_allclose(drv.actions[t][3], ref.act_from(reference_state(angle, vel), c)[0], rtol=0, atol=1e-12)


@pytest.mark.timeout(60)
def test_nodes_refuse_to_start_with_a_clear_error(checkpoints, tmp_path):
    env = {**os.environ, "ROS_DOMAIN_ID": str(DOMAIN)}
    runs = {what: subprocess.Popen([sys.executable, "-m", module, "--ros-args", "-p", f"agent:={path}"],
                                   env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for what, module, path in (("no belief", "policy_node.belief_node", checkpoints["situational"]),
                                       ("missing", "policy_node.policy_node", tmp_path / "none.safetensors"),
                                       ("told z", "policy_node.policy_node", checkpoints["oracle"]))}
    sit = checkpoints["situational"]  # the agent twice: as agent and by a deprecated alias; no agent at all
    runs.update({what: subprocess.Popen([sys.executable, "-m", module, "--ros-args", *args], env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for what, module, args in (
                     ("agent and checkpoint", "policy_node.policy_node", ["-p", f"agent:={sit}", "-p", f"checkpoint:={sit}"]),
                     ("agent and checkpoint, belief", "policy_node.belief_node",
                      ["-p", f"agent:={checkpoints['cogol']}", "-p", f"checkpoint:={checkpoints['cogol']}"]),
                     ("no agent", "policy_node.policy_node", []))})
    try:
        out = {what: p.communicate(timeout=45)[0] for what, p in runs.items()}
    finally:
        for p in runs.values():
            p.kill()
    assert runs["no belief"].returncode == 2 and "'situational' policy has no belief" in out["no belief"]
    assert runs["missing"].returncode == 2 and "no such checkpoint file" in out["missing"]
    assert runs["told z"].returncode == 2 and "'oracle' policy acts on z, which no topic carries" in out["told z"]
    for what in ("agent and checkpoint", "agent and checkpoint, belief"):
        assert runs[what].returncode == 2, out[what]
        assert "give the agent once, as agent:=FILE: agent and checkpoint were given" in out[what], out[what]
    assert runs["no agent"].returncode == 2 and out["no agent"].count("-p agent:=FILE") == 1, out["no agent"]


def test_the_agent_parameter_and_its_deprecated_aliases():
    """One `agent`: a deprecated alias gives the same config (and says which alias it was); agent with an alias, or
    both aliases, is refused naming what was given."""
    from policy_node import BeliefNodeConfig, PolicyNodeConfig, deprecation

    for name in ("checkpoint", "rule"):
        cfg = PolicyNodeConfig(**{name: "x.safetensors"})
        assert cfg == PolicyNodeConfig(agent="x.safetensors") and cfg.alias == name
        assert deprecation(cfg) == f"parameter {name} is deprecated: give -p agent:=x.safetensors " \
                                   "(the file the node acts with, by its kind)"
    assert deprecation(PolicyNodeConfig(agent="x")) is None and BeliefNodeConfig(checkpoint="x") == BeliefNodeConfig(agent="x")
    for kw, given in (({"agent": "a", "checkpoint": "b"}, "agent and checkpoint"), ({"agent": "a", "rule": "b"}, "agent and rule"),
                      ({"checkpoint": "a", "rule": "b"}, "checkpoint and rule"),
                      ({"agent": "a", "checkpoint": "b", "rule": "c"}, "agent, checkpoint and rule")):
        with pytest.raises(ValueError, match=f"give the agent once, as agent:=FILE: {given} were given"):
            PolicyNodeConfig(**kw)
    with pytest.raises(ValueError, match="agent and checkpoint were given"):
        BeliefNodeConfig(agent="a", checkpoint="b")


def test_rejections_are_logged_once_per_kind_within_the_throttle(ros, capfd):
    """A flood of one kind of bad message logs one line (rclpy's throttle) and does not hide another kind;
    the exact numbers are the counters that /diagnostics carries."""
    from cogol_ros.deploy.contract import Rejected
    from node_runtime.diagnostics import Diagnostics

    ctx, ex, add = ros
    node = add(Node("log_probe", context=ctx, namespace=f"/pn_log_{os.getpid()}"))
    diag = Diagnostics(node, "probe")
    for _ in range(5):
        diag.reject("situation", Rejected("nonfinite", "NaN or Inf"))
    diag.reject("situation", Rejected("names", "names ['x']"))
    err = capfd.readouterr().err
    assert err.count("rejected situation (nonfinite): NaN or Inf") == 1, err
    assert err.count("rejected situation (names): names ['x']") == 1, err
    assert diag.counters == {"rejected_situation_nonfinite": 5, "rejected_situation_names": 1}


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["agent", "rule"], ids=["agent", "deprecated-rule"])
def test_a_policy_node_runs_a_classical_rule_file(ros, tmp_path, capfd, name):
    """`-p agent:=FILE` with a rule file: the node acts with the rule (memory reset per episode tag),
    equal to the rule stepped offline on the same inputs; the deprecated `rule:=FILE` the same, with one warning."""
    from cogol_ros.inventory.rules import load_rule, make_rule, save_rule

    ctx, ex, add = ros
    ns = f"/pn_rule_{name}_{os.getpid()}"
    path = save_rule(make_rule("ewma-order-up-to", {"alpha": 0.3, "theta": 1.5}), tmp_path / "rule.json")
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(**{name: str(path)}, input_timeout=5.0)))
    assert capfd.readouterr().err.count(f"parameter rule is deprecated: give -p agent:={path}") == (name == "rule")
    assert pn.active and pn._diag.values["backend"] == "rule"
    lay = layout("inventory")
    drv = add(Node("rule_driver", context=ctx, namespace=ns))
    pubs = {t: drv.create_publisher(msg_type(t), t, qos(t)) for t in ("state", "situation")}
    actions = []
    drv.create_subscription(msg_type("action"), "action", lambda m: actions.append(
        (m.header.frame_id, list(m.name), np.array(m.effort))), qos("action"))
    assert spin_until(ex, lambda: pubs["state"].get_subscription_count() > 0, 10.0)
    spin_until(ex, lambda: False, 0.3)
    rng = np.random.default_rng(0)
    ref = load_rule(path)
    steps = []
    for tag in ("ep0", "ep1"):
        ref.reset()
        for t in range(4):
            s = rng.uniform(0, 20, len(lay.state_names))
            day = 2 * math.pi * t / 364
            c = np.array([rng.uniform(0, 10), math.cos(day), math.sin(day)])
            stamp = 1_000_000 * (t + 1) + (0 if tag == "ep0" else 10**9)
            n = len(actions)
            pubs["situation"].publish(msg_type("situation")(header=header(stamp, tag), name=list(lay.situation_names),
                                                            position=c.tolist()))
            pubs["state"].publish(msg_type("state")(header=header(stamp, tag), name=list(lay.joints),
                                                    position=s.tolist()))
            assert spin_until(ex, lambda: len(actions) > n), f"no action for {tag} step {t}"
            steps.append((tag, ref.step(s, c)[0]))
    assert [a[0] for a in actions] == [tag for tag, _ in steps]
    assert all(a[1] == list(lay.action_joints) for a in actions)
    for (_, _, effort), (_, expected) in zip(actions, steps):
        np.testing.assert_allclose(effort, expected, rtol=0, atol=1e-12)


# -- the sim's begin event against the checkpoint; quiet starts; the sim's safe-action holds --------------------
def sim_node(ctx, ns, **kw):
    import json

    from sim_node.sim_node import SimNode

    kw.setdefault("env_kwargs", json.dumps({"episode_length": kw.pop("length", 40)}))
    return SimNode(context=ctx, namespace=ns, parameter_overrides=params(**kw))


def log_lines(err: str, node: str, level: str) -> list[str]:
    return [line.split("]: ", 1)[1] for line in err.splitlines() if line.startswith(f"[{level}]") and f".{node}]" in line]


@pytest.mark.timeout(90)
def test_nodes_refuse_a_sim_of_another_env_with_one_message_each(ros, checkpoints, capfd):
    """A tracking checkpoint's belief and policy nodes against an inventory sim: at the sim's begin event each logs
    one ERROR naming both (env and names) and deactivates; the sim says it holds safe actions, and goes on."""
    from lifecycle_msgs.msg import State

    ctx, ex, add = ros
    ns = f"/pn_mismatch_{os.getpid()}"
    bn = add(BeliefNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"])))
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["cogol"])))
    sim = add(sim_node(ctx, ns, env="inventory", episodes=1, env_kwargs="", action_timeout=0.05,
                       z=[30.0, 0.8, 364.0, 0.8, 0.4]))
    assert spin_until(ex, lambda: not bn.active and not pn.active, 30.0), (bn.active, pn.active)
    assert bn._state_machine.current_state[0] == pn._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
    ex.spin_until_future_complete(sim.finished, timeout_sec=30.0)  # 100 days of safe actions
    assert sim.finished.done()
    err = capfd.readouterr().err
    for node in ("belief_node", "policy_node"):
        errors = log_lines(err, node, "ERROR")
        assert len(errors) == 1, err
        assert errors[0].startswith("the sim runs inventory (state ['onhand_0'") and \
            f"{checkpoints['cogol']} is for tracking (state ['robot'], situation ['target_cos', 'target_sin']" \
            f", action ['robot'])" in errors[0], errors[0]
        assert "deactivate: now inactive" in log_lines(err, node, "INFO")
    assert any("applying the safe action until the policy answers again" in line
               for line in log_lines(err, "sim_node", "WARN")), err
    assert "Traceback" not in err


@pytest.mark.timeout(90)
def test_a_normal_run_logs_no_warning_and_the_sim_logs_its_safe_action_holds(ros, checkpoints, capfd):
    """Sim and policy node started together: the start and a whole lockstep episode log nothing at WARN (waiting
    is normal); a policy deactivated mid-episode makes the sim log once that it holds safe actions, activated again
    once how many it applied, the same number the episode's end event counts as the sim's."""
    ctx, ex, add = ros
    ns = f"/pn_quiet_{os.getpid()}"
    events = []
    watch = add(Node("watch", context=ctx, namespace=ns))
    watch.create_subscription(msg_type("episode"), "episode", lambda m: events.append(__import__("json").loads(m.data)),
                              qos("episode"))
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=checkpoints["situational"],
                                                                              input_timeout=5.0)))
    sim = add(sim_node(ctx, ns, z=[1.5], episodes=2, length=60, action_timeout=10.0))  # a loaded machine only waits
    assert spin_until(ex, lambda: len(events) >= 2, 30.0)  # the first episode ran on the policy
    quiet = capfd.readouterr().err
    assert not log_lines(quiet, "sim_node", "WARN") and not log_lines(quiet, "policy_node", "WARN"), quiet
    assert "[ERROR]" not in quiet, quiet
    begins = [e for e in events if e["event"] == "begin"]
    assert spin_until(ex, lambda: len([e for e in events if e["event"] == "begin"]) == 2, 10.0)
    sim.set_parameters([Parameter("action_timeout", value=0.05)])  # from the next step
    steps = int(sim._diag.counters["steps"])
    assert spin_until(ex, lambda: sim._diag.counters["steps"] >= steps + 3, 10.0)
    pn.trigger_deactivate()
    spin_until(ex, lambda: False, 0.5)  # ten or so steps of the sim's safe action
    pn.trigger_activate()
    ex.spin_until_future_complete(sim.finished, timeout_sec=30.0)
    assert sim.finished.done()
    assert spin_until(ex, lambda: len([e for e in events if e["event"] == "end"]) == 2, 10.0)
    err = capfd.readouterr().err
    held = [line for line in log_lines(err, "sim_node", "WARN") if "applying the safe action" in line]
    back = [line for line in log_lines(err, "sim_node", "INFO") if line.startswith("actions from the policy again")]
    assert len(held) == 1 and len(back) == 1, err
    n = int(back[0].split(" after ")[1].split()[0])
    end = [e for e in events if e["event"] == "end"][-1]
    # the hold's safe actions are the sim's of that episode (plus perhaps one the re-activated policy was too late for)
    assert 5 < n <= end["safe_actions_by"]["sim"] <= n + 2, (n, end)
    assert len(begins) >= 1
