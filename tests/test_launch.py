"""`cogol up` and the launch file come from one description (`cogol_bringup.stack.processes`); start arguments
are checked with a clear message. Tested without the launch package (not installable here)."""
import dataclasses
import importlib.util
import sys
from pathlib import Path

import pytest

from cogol_bringup.stack import LAUNCH_ONLY, StackConfig, check_namespace, launch_config, plan, processes

REPO = Path(__file__).resolve().parents[1]
ASSET = str(REPO / "cogol_ros" / "assets" / "tracking_cogol.safetensors")
SITUATIONAL = str(REPO / "cogol_ros" / "assets" / "tracking_situational.safetensors")


@pytest.fixture(scope="module")
def launch_file():
    spec = importlib.util.spec_from_file_location("cogol_launch", REPO / "cogol_bringup" / "launch" / "cogol.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)  # imports without the launch package
    return mod


def test_the_launch_arguments_are_the_stack_config_fields(launch_file):
    args = {name: (default, doc) for name, default, doc in launch_file.launch_arguments()}
    assert set(args) == {f.name for f in dataclasses.fields(StackConfig)} - set(LAUNCH_ONLY) | {"checkpoint"}
    assert args["agent"][0] == "" and args["checkpoint"][0] == ""  # required: agent:= (or its deprecated alias)
    assert args["record"][0] == "" and args["episodes"][0] == "1" and args["namespace"][0] == "/cogol"
    assert all(doc for _, doc in args.values()), [n for n, (_, d) in args.items() if not d]


def test_launch_arguments_give_the_processes_cogol_up_starts(tmp_path):
    bag = str(tmp_path / "bag")
    from_launch = launch_config({"agent": ASSET, "z": "[3.0]", "episodes": "2", "seed": "4", "record": bag,
                                 "feed": "process", "namespace": "hd", "env": "", "env_kwargs": "", "mode": "lockstep"})
    direct = StackConfig(ASSET, z=[3.0], episodes=2, seed=4, record=bag, feed="process", namespace="/hd")
    assert processes(from_launch) == processes(direct)
    assert plan(from_launch) == plan(direct)
    procs = {p.name: p for p in processes(direct)}
    assert list(procs) == ["recorder", "belief_node", "policy_node", "situation_feed", "sim_node"]
    # state: policy, recorder, feed; episode: recorder, feed, and the policy and belief nodes (they reset on it)
    assert procs["sim_node"].parameters["wait_for"] == "state:3,situation:3,reward:1,episode:4"
    assert procs["recorder"].parameters["after"] == ["belief", "action"]
    assert "start_delay" not in procs["sim_node"].parameters and "settle" not in procs["sim_node"].parameters
    # recording off is the default; "false" reads as off too
    no_rec = launch_config({"agent": SITUATIONAL, "record": "false"})
    assert [p.name for p in processes(no_rec)] == ["policy_node", "sim_node"]
    with pytest.raises(ValueError, match="agent:=FILE is required"):
        launch_config({"z": "1"})
    with pytest.raises(ValueError, match="episodes:='two' is not a int"):
        launch_config({"agent": ASSET, "episodes": "two"})


def test_the_deprecated_checkpoint_launch_argument_is_agent_with_one_warning():
    """`checkpoint:=FILE` (the old launch argument) starts what `agent:=FILE` starts, warning once that agent is its
    name now; both together are refused, so no run silently picks one."""
    warned = []
    old = launch_config({"checkpoint": ASSET, "z": "[3.0]"}, warn=warned.append)
    assert plan(old) == plan(launch_config({"agent": ASSET, "z": "[3.0]"}, warn=warned.append))
    assert warned == [f"launch argument checkpoint:= is deprecated: give agent:={ASSET}"]
    names = {p.name: p.parameters for p in processes(old)}
    assert names["belief_node"]["agent"] == ASSET and names["policy_node"]["agent"] == ASSET
    assert not any(k in ("checkpoint", "rule") for params in names.values() for k in params)
    with pytest.raises(ValueError, match="give agent:=FILE only: checkpoint:= is its deprecated alias"):
        launch_config({"agent": ASSET, "checkpoint": SITUATIONAL})


def test_generate_launch_description_without_the_launch_package_says_what_to_use(launch_file):
    if launch_file.LaunchDescription is not None:
        pytest.skip("the launch package is installed here")
    with pytest.raises(RuntimeError, match="cogol up"):
        launch_file.generate_launch_description()


@pytest.mark.parametrize("ns, expected", [("hd", "/hd"), ("/hd", "/hd"), ("/site_2/hd", "/site_2/hd"), ("/", "/")])
def test_namespaces_are_made_absolute(ns, expected):
    assert check_namespace(ns) == expected
    assert StackConfig(ASSET, namespace=ns).namespace == expected


@pytest.mark.parametrize("ns", ["", "9hd", "/hd/", "/a//b", "h-d", "/a b"])
def test_bad_namespaces_are_refused_with_a_clear_message(ns):
    with pytest.raises(ValueError, match="namespace"):
        StackConfig(ASSET, namespace=ns)


@pytest.mark.parametrize("field, value, words", [
    ("episodes", 0, "episodes must be an integer >= 1"), ("seed", -1, "seed must be"),
    ("mode", "fast", "mode must be lockstep or realtime"), ("action_timeout", 0.0, "action_timeout must be"),
    ("rate", float("inf"), "rate must be"), ("domain_id", 300, "domain_id must be"),
    ("feed", "udp", "feed must be"), ("agent", "/nonexistent.safetensors", "agent /nonexistent.safetensors is")])
def test_bad_start_arguments_are_refused(field, value, words):
    kw = {"agent": ASSET, field: value}
    with pytest.raises(ValueError, match=words):
        StackConfig(**kw)


def test_cogol_up_refuses_a_bad_namespace_before_starting_anything(capsys, tmp_path):
    from cogol_ros.cli import main

    assert main(["up", ASSET, "--namespace", "h-d"]) == 2
    assert "namespace 'h-d' is not a valid ROS namespace" in capsys.readouterr().err
    existing = tmp_path / "bag"
    existing.mkdir()
    assert main(["up", ASSET, "--record", str(existing)]) == 2
    assert "exists" in capsys.readouterr().err


# -- the launch file's exit handling (a pure function of the exit event) and its processes ------------------------
RULE = str(REPO / "cogol_ros" / "assets" / "inventory_ewma.json")


@pytest.mark.parametrize("name, rc, shutting_down, expected", [
    ("sim_node", 0, False, (True, "the sim finished its episodes", None)),
    ("sim_node", 2, False, (True, "sim_node exited with code 2 (it could not start: its FATAL line above says why)", 2)),
    ("sim_node", -9, False, (True, "sim_node exited with code 137 (SIGKILL: killed, or its stop had to be forced)", 137)),
    ("policy_node", 2, False, (True, "policy_node exited with code 2 (it could not start: its FATAL line above says "
                                     "why) before the sim finished", 2)),
    ("recorder", 1, False, (True, "recorder exited with code 1 (it failed at its job: its ERROR line above says "
                                  "what) before the sim finished", 1)),
    ("situation_feed", 0, False, (False, "situation_feed exited", None)),  # a replay that ran out: nothing to do
    ("sim_node", 2, True, (False, "sim_node exited while the launch shuts down", None)),  # Ctrl-C: the stop itself
    ("policy_node", -15, True, (False, "policy_node exited while the launch shuts down", None))])
def test_the_launch_exits_with_the_sims_code(launch_file, name, rc, shutting_down, expected):
    """What `ros2 launch` does at a node's exit: the sim's exit shuts it down with the sim's code (0 after its
    episodes), another node's failure with that node's code, the same rule `cogol up` follows."""
    from cogol_bringup.stack import on_process_exit

    plan = launch_file.launch_exit(name, rc, shutting_down)
    assert (plan.shutdown, plan.reason, plan.exit_code) == expected
    if not shutting_down:
        d = on_process_exit(name, rc)
        assert (d.stop, d.message, d.code if d.failed else None) == expected


class FakeLaunch:
    """Just enough of `launch` and `launch_ros` for the launch file to build its description here: each class
    records its arguments; `handle` runs an OnProcessExit handler on a fake exit event."""

    modules = ("launch", "launch.actions", "launch.event_handlers", "launch.events", "launch_ros",
               "launch_ros.actions")

    def __init__(self, monkeypatch):
        import types

        def recorder(kind):
            return type(kind, (), {"__init__": lambda self, *a, **kw: self.__dict__.update(args=a, **kw)})

        mods = {m: types.ModuleType(m) for m in self.modules}
        mods["launch"].LaunchDescription = recorder("LaunchDescription")
        for n in ("DeclareLaunchArgument", "EmitEvent", "LogInfo", "OpaqueFunction", "RegisterEventHandler"):
            setattr(mods["launch.actions"], n, recorder(n))
        mods["launch.event_handlers"].OnProcessExit = recorder("OnProcessExit")
        mods["launch.events"].Shutdown = recorder("Shutdown")
        mods["launch_ros.actions"].Node = recorder("Node")
        for m, mod in mods.items():
            monkeypatch.setitem(sys.modules, m, mod)


def test_the_launch_description_starts_the_processes_cogol_up_runs(monkeypatch, tmp_path):
    """With launch and launch_ros present (faked here: not installable), the launch file's nodes are
    `processes(cfg)` of its arguments (package, executable, namespace, parameters), each with the launcher's pid
    for the parent watch, each with an exit handler; a rule file is a valid agent:= as for `cogol up`."""
    import os
    import types

    from cogol_bringup.stack import PARENT_ENV

    FakeLaunch(monkeypatch)
    spec = importlib.util.spec_from_file_location("cogol_launch_full", REPO / "cogol_bringup" / "launch" / "cogol.launch.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    desc = mod.generate_launch_description()
    args = {a.args[0]: a for a in desc.args[0] if type(a).__name__ == "DeclareLaunchArgument"}
    assert set(args) == {n for n, _, _ in mod.launch_arguments()}
    bag = str(tmp_path / "bag")
    for checkpoint, extra in ((ASSET, {"z": "[3.0]", "record": bag, "feed": "process"}), (RULE, {"episodes": "2"})):
        context = types.SimpleNamespace(launch_configurations={"agent": checkpoint, **extra})
        entities = desc.args[0][-1].function(context)
        nodes = [e for e in entities if type(e).__name__ == "Node"]
        handlers = [e for e in entities if type(e).__name__ == "RegisterEventHandler"]
        cfg = launch_config({"agent": checkpoint, **extra})
        want = processes(cfg)
        assert [(n.package, n.executable, n.namespace, n.parameters) for n in nodes] == \
            [(p.package, p.executable, cfg.namespace, [p.parameters]) for p in want]
        assert all(n.additional_env == {PARENT_ENV: str(os.getpid())} for n in nodes)
        assert [h.args[0].target_action for h in handlers] == nodes
        if checkpoint == RULE:
            assert [p.name for p in want] == ["policy_node", "kpi_node", "sim_node"]
            assert want[0].parameters["agent"] == RULE and cfg.env == "inventory"
    # the sim's handler: a failed sim logs, shuts down, and makes the launch's exit code the sim's
    sim_handler = handlers[-1].args[0].on_exit
    exits = []
    monkeypatch.setattr(mod, "_exit_with", exits.append)
    actions = sim_handler(types.SimpleNamespace(returncode=2), types.SimpleNamespace(is_shutdown=False))
    assert [type(a).__name__ for a in actions] == ["LogInfo", "EmitEvent"] and exits == [2]
    assert "sim_node exited with code 2" in actions[1].event.reason
    assert sim_handler(types.SimpleNamespace(returncode=0), types.SimpleNamespace(is_shutdown=True)) == []


def test_launch_arguments_take_a_rule_file_as_cogol_up_does():
    cfg = launch_config({"agent": RULE, "record": "false"})
    assert cfg.is_rule and cfg.env == "inventory" and [p.name for p in processes(cfg)][0] == "policy_node"


def test_rt_priority_schedules_the_loop_processes_only(tmp_path):
    from node_runtime.process import RT_PRIORITY_ENV

    from_launch = launch_config({"agent": ASSET, "rt_priority": "20", "record": str(tmp_path / "bag"),
                                 "feed": "process", "mode": "realtime"})
    assert from_launch.rt_priority == 20
    envs = {p.name: p.env for p in processes(from_launch)}
    assert envs == {"recorder": {}, "belief_node": {RT_PRIORITY_ENV: "20"}, "policy_node": {RT_PRIORITY_ENV: "20"},
                    "situation_feed": {}, "sim_node": {RT_PRIORITY_ENV: "20"}}
    composed = processes(StackConfig(ASSET, compose=True, rt_priority=5))
    assert {p.name: p.env for p in composed} == {"agent": {RT_PRIORITY_ENV: "5"}, "sim_node": {RT_PRIORITY_ENV: "5"}}
    assert all(not p.env for p in processes(StackConfig(ASSET)))  # the default scheduler by default
    for bad in (-1, 100, 2.5, True):
        with pytest.raises(ValueError, match="rt_priority must be an integer 0..99"):
            StackConfig(ASSET, rt_priority=bad)
    with pytest.raises(ValueError, match="rt_priority:='high' is not a int"):
        launch_config({"agent": ASSET, "rt_priority": "high"})


def test_a_composed_agent_takes_the_situation_from_its_belief_node():
    """Its policy node subscribes no `situation` (the belief node hands c_t over with b_t), so the sim waits for
    one situation subscriber fewer than with separate nodes."""
    sep = {p.name: p for p in processes(StackConfig(ASSET))}["sim_node"].parameters["wait_for"]
    comp = {p.name: p for p in processes(StackConfig(ASSET, compose=True))}["sim_node"].parameters["wait_for"]
    assert "situation:2" in sep.split(",") and "situation:1" in comp.split(",")


INVENTORY = str(REPO / "cogol_ros" / "assets" / "inventory_cogol.safetensors")


@pytest.mark.parametrize("env_kwargs", [None, "{}"], ids=["checkpoints-kwargs", "empty-kwargs"])
def test_a_checkpoint_of_another_env_is_refused_once_naming_the_env(env_kwargs):
    """`ros2 launch ... agent:=inventory_cogol.safetensors env:=tracking` (with or without env_kwargs:='{}'):
    one ValueError naming both envs before any node starts (the launch then fails, non-zero), where the belief and
    policy nodes refused the sim and the sim stepped on safe actions, or the sim refused the inventory kwargs
    with a message about kwargs. The API and a rule file the same way."""
    args = {"agent": INVENTORY, "env": "tracking", **({"env_kwargs": env_kwargs} if env_kwargs else {})}
    with pytest.raises(ValueError) as e:
        launch_config(args)
    text = str(e.value)
    assert text.startswith("env mismatch:") and "is for the inventory env" in text and "would run tracking" in text
    assert "kwargs" not in text, text
    with pytest.raises(ValueError, match="env mismatch: checkpoint .* is for the inventory env"):
        StackConfig(INVENTORY, env="tracking", env_kwargs={})
    with pytest.raises(ValueError, match="env mismatch: rule file .* is for the inventory env"):
        StackConfig(RULE, env="tracking")
    assert launch_config({"agent": INVENTORY}).env == "inventory"  # without env:=, the agent's


def test_env_kwargs_that_change_the_layout_are_refused_naming_the_channels():
    """env_kwargs that give the sim other messages than the checkpoint's (three SKUs for a one-SKU policy): refused
    before any start, naming what differs; env_kwargs the env refuses are left to the sim (its FATAL line)."""
    with pytest.raises(ValueError, match=r"layout mismatch: with env_kwargs \{'num_skus': 3\}.*situation: the sim "
                                         r"\['demand_0', 'demand_1', 'demand_2'"):
        launch_config({"agent": INVENTORY, "env_kwargs": '{"num_skus": 3}'})
    assert StackConfig(ASSET, env_kwargs={"bogus": 1}).env_kwargs == {"bogus": 1}


@pytest.mark.timeout(120)
def test_cogol_up_refuses_a_layout_mismatch_at_once_and_exits_non_zero(tmp_path):
    """`cogol up inventory_cogol.safetensors --env-arg num_skus=3`: exit 2 and one error line, within seconds and
    without starting a node (before: the nodes refused the sim's first episode and the sim ran its episodes on safe
    actions, exit 0)."""
    import os
    import subprocess

    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", INVENTORY, "--env-arg", "num_skus=3",
                           "--episodes", "1", "--record", str(tmp_path / "bag"), "--namespace", f"/mismatch_{os.getpid()}"],
                          cwd=REPO, capture_output=True, text=True, timeout=60,
                          env={**os.environ, "ROS_DOMAIN_ID": str(150 + os.getpid() % 50)})
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    errors = [line for line in proc.stderr.splitlines() if "mismatch" in line]
    assert len(errors) == 1 and errors[0].startswith("cogol: error: layout mismatch"), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "episode" not in proc.stdout and not (tmp_path / "bag").exists()


def test_realtime_is_one_switch_for_the_loops_configuration(tmp_path):
    """`realtime` (cogol up --realtime, launch realtime:=true): the composed agent on the export, SCHED_FIFO 20 (or
    the rt_priority given) and locked memory on the loop's processes only; a .safetensors is refused with the
    command that exports it; the launch argument gives the same processes as cogol up's option."""
    from cogol_ros.deploy.onnx_export import export
    from cogol_bringup.stack import REALTIME_PRIORITY
    from node_runtime.process import LOCK_MEMORY_ENV, RT_PRIORITY_ENV

    folder = str(export(ASSET, tmp_path / "export").paths["actor"].parent)
    cfg = StackConfig(folder, realtime=True, record=str(tmp_path / "bag"))
    assert cfg.compose and cfg.rt_priority == REALTIME_PRIORITY == 20
    loop = {RT_PRIORITY_ENV: "20", LOCK_MEMORY_ENV: "1"}
    assert {p.name: p.env for p in processes(cfg)} == {"recorder": {}, "agent": loop, "sim_node": loop}
    assert StackConfig(folder, realtime=True, rt_priority=30).rt_priority == 30
    from_launch = launch_config({"agent": folder, "realtime": "true", "record": str(tmp_path / "bag")})
    assert plan(from_launch) == plan(cfg)
    assert not launch_config({"agent": folder, "realtime": "False"}).realtime
    with pytest.raises(ValueError, match=r"realtime runs .* ONNX export.*cogol export"):
        StackConfig(ASSET, realtime=True)
    with pytest.raises(ValueError, match="realtime:='fast' is not true or false"):
        launch_config({"agent": folder, "realtime": "fast"})
