"""A new env is its module, its adapter and its registration, nothing else: a toy env defined here and registered
with `register_env` alone is trained by `cogol train`, loaded by the policy node's loader, stepped by the sim loop
with the messages the nodes exchange, recorded into a bag, reported by `cogol report` (its own report section and
KPI), described by the stack (its step topic recorded, no action_cmd mirror from the policy) and demonstrated by
`cogol demo` (its own scenario)."""
from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from cogol_ros.deploy.bag import JOINT_STATE, STRING, BagWriter, qos_profile, string_cdr, typestore
from cogol_ros.deploy.contract import episode_event, layout, ns_to_stamp
from cogol_ros.deploy.report import ReportSection, vectors
from cogol_ros.envs import ENVS, EnvEntry, adapter, register_env
from cogol_ros.envs.adapters import KPI, EnvAdapter, StepTopic
from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess

# -- the toy env: its module (spec, process, plant, adapter) ---------------------------------------------------

SPEC = CSMDPSpec(name="toy", state_names=("cart_x",), situation_names=("goal_g",), action_names=("push",),
                 z_names=("drift",), action_low=(-1.0,), action_high=(1.0,), episode_length=20,
                 z_sets={"train": ((0.05,), (-0.05,)), "test": ((0.1,),)}, dt=0.1)


class DriftingGoal(SituationProcess):
    """g' = g + z + 0.01 eps: a goal drifting at z per step."""

    names, z_names = SPEC.situation_names, SPEC.z_names

    def initial(self, z, rng):
        return rng.uniform(-1.0, 1.0, size=(len(z), 1))

    def step(self, c, z, rng):
        return c + z[:, :1] + 0.01 * rng.standard_normal((len(c), 1))


class ToyVec(BatchedCSMDP):
    spec_ = SPEC

    def __init__(self, num_envs: int = 1, z=None, z_set: str = "train", autoreset: bool = True,
                 episode_length: int | None = None):
        self.process = DriftingGoal()
        self.x = np.zeros(num_envs)
        super().__init__(num_envs, z, z_set, autoreset, episode_length)

    def _reset_plant(self, idx, rng):
        self.x[idx] = rng.uniform(-1.0, 1.0, size=len(idx))

    def _plant_state(self):
        return self.x[:, None]

    def _plant_step(self, action, situation):
        gap = np.abs(self.x - situation[:, 0])
        self.x = self.x + 0.5 * action[:, 0]
        return -gap, np.zeros(self.num_envs, dtype=bool), {"gap": gap, "push": action.copy()}


class ToyEnv(SingleCSMDPEnv):
    batched_cls = ToyVec


class ToySection(ReportSection):
    """The toy's report section: the mean distance from cart to goal, from the recorded state and situation."""

    def episode(self, i):
        ep, steps = self.rec.episodes[i], self.rec.steps[i]
        x = vectors(ep, "state", ("cart_x",), "position", steps)[:, 0]
        g = vectors(ep, "situation", ("goal_g",), "position", steps)[:, 0]
        return {"kpis": {"mean_gap": float(np.mean(np.abs(x - g)))}}, {"gap": np.abs(x - g)}

    def fields(self):
        return {"toy_section": True}

    def plot(self, axes, series, row, tag, dt):
        axes[0].plot(np.arange(len(series["gap"])) * dt, series["gap"])


DEMOS = []


def toy_demo(cfg) -> None:
    DEMOS.append(cfg)
    print(f"toy demo: seed {cfg.seed}, out {cfg.out}")


ADAPTER = EnvAdapter(step_topics=(StepTopic("action_cmd", lambda info, state: info["push"]),),
                     kpis=(KPI("mean_gap", "mean gap"),), report_section=f"{__name__}:ToySection",
                     demo=f"{__name__}:toy_demo")


# -- registration, and the paths a new env goes through -------------------------------------------------------

@pytest.fixture(scope="module")
def toy():
    """Registered through `register_env` alone (and removed afterwards: other tests iterate over ENVS)."""
    register_env("toy", EnvEntry("cogol/Toy-v0", __name__, "ToyEnv", "ToyVec"))
    try:
        yield "toy"
    finally:
        ENVS.pop("toy", None)
        gym.registry.pop("cogol/Toy-v0", None)


@pytest.fixture(scope="module")
def toy_checkpoint(toy, tmp_path_factory):
    from cogol_ros.cli import main

    out = tmp_path_factory.mktemp("toy_run")
    assert main(["train", "--env", "toy", "--algo", "situational", "--steps", "300", "--learning-starts", "100",
                 "--num-envs", "2", "--hidden", "16,16", "--batch-size", "16", "--seed", "0", "--out", str(out),
                 "--quiet", "--no-tensorboard"]) == 0
    (path,) = sorted(out.rglob("policy.safetensors"))
    return str(path)


def _joint(names, stamp, tag, position=(), effort=()):
    store = typestore()
    header = store.types["std_msgs/msg/Header"]
    sec, nanosec = ns_to_stamp(stamp)
    msg = store.types[JOINT_STATE](header=header(stamp=store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                                 frame_id=tag), name=list(names),
                                   position=np.asarray(position, np.float64), velocity=np.zeros(0),
                                   effort=np.asarray(effort, np.float64))
    return store.serialize_cdr(msg, JOINT_STATE)


def _floats(values):
    store = typestore()
    msg = store.types["std_msgs/msg/Float64MultiArray"](
        layout=store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.asarray(values, np.float64))
    return store.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray")


def _run_and_record(checkpoint, bag_path, episodes=2, name_env=True):
    """The sim loop and the policy exchanging the contract's messages, episode by episode, each message written into
    a bag as the recorder would; returns per episode the loop's (return, mean gap, step-topic values)."""
    from policy_node import agent_input, load_agent
    from sim_node.loop import SimConfig, SimLoop

    policy, lay = load_agent(checkpoint)
    assert agent_input(policy).topics == ("state", "situation")
    loop = SimLoop(SimConfig(env="toy", z=(0.1,), seed=3, episodes=episodes))
    clock, out = 10**18, []
    with BagWriter(bag_path) as bag:
        for t in ("state", "situation", "action", "reward", "episode", "action_cmd"):
            bag.add_topic(f"/toy/{t}", {"episode": STRING, "action_cmd": "std_msgs/msg/Float64MultiArray"}.get(t, JOINT_STATE),
                          [qos_profile()])
        while not loop.finished:
            clock += 10**6
            ep = loop.begin(clock)
            extra = {"env": "toy", "env_kwargs": {}} if name_env else {}
            bag.write("/toy/episode", clock, string_cdr(episode_event("begin", ep.tag, ns_to_stamp(clock), z=ep.z,
                                                                      seed=ep.seed, **extra)))
            gaps, cmds, done = [], [], False
            while not done:
                stamp = clock = clock + 10**7
                names, position, velocity = lay.state_to_joint(loop.state)  # what the sim publishes
                bag.write("/toy/state", stamp + 1, _joint(names, stamp, ep.tag, position))
                bag.write("/toy/situation", stamp + 1, _joint(lay.situation_names, stamp, ep.tag, loop.situation))
                s = lay.joint_to_state(names, position, velocity)  # what the policy node reads
                c = lay.situation_from(lay.situation_names, loop.situation)
                effort = policy.act_from(s[None], situation=c[None])[0]
                bag.write("/toy/action", stamp + 3, _joint(lay.action_joints, stamp, ep.tag, effort=effort))
                gaps.append(abs(loop.state[0] - loop.situation[0]))
                res = loop.step(loop.read_action(lay.action_joints, effort))  # what the sim reads back
                bag.write("/toy/reward", stamp + 5, _joint(["reward", *res.terms], stamp, ep.tag,
                                                           [res.reward, *res.terms.values()]))
                for topic, values in res.topics.items():
                    bag.write(f"/toy/{topic}", stamp + 6, _floats(values))
                cmds.append(res.topics["action_cmd"])
                done = res.done
            ep = loop.end()
            bag.write("/toy/episode", clock + 9, string_cdr(episode_event(
                "end", ep.tag, ns_to_stamp(clock), steps=ep.steps, safe_actions=ep.safe_actions,
                **{"return": ep.ret})))
            out.append((ep.ret, float(np.mean(gaps)), np.asarray(cmds)))
    return out


def test_a_registered_toy_env_is_made_laid_out_and_adapted(toy):
    env = gym.make("cogol/Toy-v0")
    obs, _ = env.reset(seed=0)
    assert obs["state"].shape == (1,) and obs["situation"].shape == (1,)
    assert adapter(toy) is ADAPTER and adapter(toy).policy_topics == ("action",)  # the sim publishes action_cmd
    lay = layout(toy)
    assert (lay.state_kind, lay.joints, lay.action_joints) == ("vector", ("cart_x",), ("push",))


def test_the_toy_runs_through_the_sim_loop_the_policy_and_the_report(toy, toy_checkpoint, tmp_path, capsys):
    from cogol_ros.cli import main
    from cogol_ros.deploy.report import build_report, write_report

    ran = _run_and_record(toy_checkpoint, tmp_path / "bag")
    for (ret, _, cmds), (other, _, _) in zip(ran, ran[1:]):
        assert ret != other  # two episodes, two seeds
    for _, _, cmds in ran:
        assert cmds.shape == (20, 1) and np.all(np.abs(cmds) <= 1.0)  # the step topic: the push applied
    report = write_report(tmp_path / "bag", tmp_path / "report")
    assert report["env"] == "toy" and report["toy_section"] is True and report["notes"] == []
    assert report["missing"] == ["belief"]  # a situational policy: no belief, and the toy's section needs none
    assert report["plotted_episodes"] == [e["tag"] for e in report["episodes"]]
    for e, (ret, gap, _) in zip(report["episodes"], ran):
        assert e["steps"] == 20 and e["return"] == pytest.approx(ret, abs=1e-9)
        assert e["kpis"]["mean_gap"] == pytest.approx(gap, abs=1e-12)
        assert e["kpis"]["mean_gap"] == pytest.approx(-e["return"] / 20, abs=1e-9)  # the reward is minus the gap
    # a bag whose events do not name the env is told apart by its channel names (the toy's default layout)
    _run_and_record(toy_checkpoint, tmp_path / "unnamed", episodes=1, name_env=False)
    assert build_report(tmp_path / "unnamed")[0]["env"] == "toy"
    assert main(["report", str(tmp_path / "bag"), "--out", str(tmp_path / "cli")]) == 0
    out = capsys.readouterr().out
    assert f"mean gap {report['episodes'][0]['kpis']['mean_gap']:.3f}" in out
    assert json.loads((tmp_path / "cli" / "report.json").read_text())["env"] == "toy"


def test_the_stack_describes_the_toys_nodes(toy, toy_checkpoint, tmp_path):
    from cogol_bringup.stack import StackConfig, processes

    procs = {p.name: p for p in processes(StackConfig(toy_checkpoint, env="toy", record=str(tmp_path / "b")))}
    assert list(procs) == ["recorder", "policy_node", "sim_node"]
    assert procs["recorder"].parameters["topics"] == ["state", "situation", "action", "reward", "episode", "action_cmd"]
    assert "action_cmd:1" in procs["sim_node"].parameters["wait_for"].split(",")  # the recorder hears every push
    with pytest.raises(ValueError, match="not sim topics"):
        processes(StackConfig(toy_checkpoint, env="toy", listeners={"warehouse": 1}))


def test_cogol_demo_runs_the_toys_scenario(toy, capsys):
    from cogol_ros.cli import main

    DEMOS.clear()
    assert main(["demo", "--skip-tracking", "--skip-inventory", "--skip-lost-sales", "--seed", "7", "--out", "out/toy"]) == 0
    assert [c.seed for c in DEMOS] == [7] and "toy demo: seed 7, out out/toy" in capsys.readouterr().out
    DEMOS.clear()
    assert main(["demo", "--skip-tracking", "--skip-inventory", "--skip-lost-sales", "--skip-toy"]) == 0 and DEMOS == []
