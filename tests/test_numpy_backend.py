"""The numpy backend (`backend:=numpy`): a `cogol export` evaluated without onnxruntime or torch acts as the
checkpoint does, refuses what it does not evaluate with the backend that does, and keeps its processes free of
both runtimes."""
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from cogol_ros.deploy import onnx_export
from cogol_ros.envs import get_spec
from cogol_ros.learn import backends
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.numpy_graph import GraphError, NumpyGraph
from cogol_ros.learn.numpy_policy import NumpyPolicy
from cogol_ros.learn.onnx_policy import ACTOR_FILE, ENCODER_FILE, ExportError
from cogol_ros.learn.policy import Policy
from test_onnx_export import record_episodes

REPO = Path(__file__).resolve().parents[1]
ASSETS = REPO / "cogol_ros" / "assets"
SHIPPED = ["tracking_cogol", "inventory_cogol", "tracking_situational"]
"""Every shipped checkpoint `cogol export` exports (the hindsight files are agents with their own memory)."""
TOL = 1e-5
DOMAIN = random.SystemRandom().randint(1, 101)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    root = tmp_path_factory.mktemp("exports")
    return {name: onnx_export.export(ASSETS / f"{name}.safetensors", root / name).paths["actor"].parent
            for name in SHIPPED}


@pytest.mark.parametrize("name", SHIPPED)
def test_beliefs_and_actions_equal_torch_and_onnxruntime_on_recorded_episodes(exports, name):
    """Torch's episodes replayed through the numpy backend step by step: every belief and action within 1e-5 of
    torch's, and of onnxruntime's on the same export."""
    ort = pytest.importorskip("onnxruntime")
    assert ort is not None
    from cogol_ros.learn.onnx_policy import OnnxPolicy

    torch_policy = Policy.load(ASSETS / f"{name}.safetensors")
    meta = torch_policy.meta
    spec = get_spec(meta["env"], **meta.get("env_kwargs", {}))
    rec = record_episodes(torch_policy, meta["env"], spec.z_set("test")[-1], 4, 11, meta.get("env_kwargs", {}))
    numpy_policy, onnx_policy = NumpyPolicy.load(exports[name], num_streams=4), OnnxPolicy.load(exports[name], 4)
    assert numpy_policy.backend == "numpy" and numpy_policy.uses_belief == torch_policy.uses_belief
    numpy_policy.reset()
    onnx_policy.reset()
    worst = {"belief": 0.0, "action": 0.0, "onnx": 0.0}
    for t in range(len(rec["state"])):
        if numpy_policy.uses_belief:
            b = numpy_policy.update_belief(rec["situation"][t])
            worst["belief"] = max(worst["belief"], float(np.abs(b - rec["belief"][t]).max()))
            worst["onnx"] = max(worst["onnx"], float(np.abs(b - onnx_policy.update_belief(rec["situation"][t])).max()))
        a = numpy_policy.act_from(rec["state"][t], rec["situation"][t], rec["belief"][t])
        worst["action"] = max(worst["action"], float(np.abs(a - rec["action"][t]).max()))
        ao = onnx_policy.act_from(rec["state"][t], rec["situation"][t], rec["belief"][t])
        worst["onnx"] = max(worst["onnx"], float(np.abs(a - ao).max()))
    assert len(rec["state"]) == meta["episode_length"]
    assert max(worst.values()) <= TOL, worst


def test_offline_evaluation_on_numpy_equals_the_checkpoint(exports):
    """`evaluate_policy` takes the numpy policy (batched streams, `with_streams`) as it takes the checkpoint."""
    a = evaluate_policy(Policy.load(ASSETS / "tracking_cogol.safetensors"), "tracking", [[3.0]], episodes=3, seed=2)
    b = evaluate_policy(NumpyPolicy.load(exports["tracking_cogol"]), "tracking", [[3.0]], episodes=3, seed=2)
    assert b["per_z"][0]["mean"] == pytest.approx(a["per_z"][0]["mean"], abs=1e-3)


def test_backend_choice_and_refusals(exports, tmp_path, monkeypatch):
    """numpy runs an export and only an export; auto picks onnx where onnxruntime is installed; an unknown
    backend and a graph file of another format are refused with what to do."""
    folder, ckpt = exports["tracking_cogol"], ASSETS / "tracking_cogol.safetensors"
    assert backends.resolve(folder, "numpy") == "numpy"
    assert backends.resolve(folder) == ("onnx" if backends.onnxruntime_installed() else "numpy")
    assert backends.load(folder, "numpy").backend == "numpy"
    monkeypatch.setattr(backends, "onnxruntime_installed", lambda: False)  # as where it is not installed at all
    assert backends.resolve(folder) == "numpy" and backends.load(folder).backend == "numpy"
    with pytest.raises(ValueError, match="backend numpy runs an export.*cogol export"):
        backends.resolve(ckpt, "numpy")
    with pytest.raises(ValueError, match="backends onnx and numpy run the export"):
        backends.resolve(folder, "torch")
    with pytest.raises(ValueError, match="backend must be one of auto, torch, onnx, numpy"):
        backends.resolve(folder, "tflite")
    p = NumpyPolicy.load(folder / ACTOR_FILE)  # one file and its sibling, as OnnxPolicy
    assert set(p.paths) == {"actor", "encoder_step"}
    bad = tmp_path / ACTOR_FILE
    bad.write_bytes(b"\x0a\xff\xff\xff")  # field 1, its length a varint cut short
    with pytest.raises(ExportError, match="not a readable ONNX model"):
        NumpyPolicy.load(bad)


def _with_node_changed(src: Path, dst: Path, change) -> Path:
    model = onnx.load(src)
    change(model.graph)
    dst.mkdir(parents=True, exist_ok=True)
    onnx.save(model, dst / src.name)
    return dst / src.name


def test_an_operator_or_attribute_it_does_not_evaluate_is_refused_naming_onnx(exports, tmp_path):
    """A graph with an operator outside `OPS`, or a GRU run in reverse, is refused at load in one line that names
    backend:=onnx; onnxruntime loads the same files."""
    folder = exports["tracking_cogol"]

    def tanh_to_erf(g):
        next(n for n in g.node if n.op_type == "Tanh").op_type = "Erf"

    def gru_reverse(g):
        gru = next(n for n in g.node if n.op_type == "GRU")
        gru.attribute.append(helper.make_attribute("direction", "reverse"))

    for change, src, what in ((tanh_to_erf, folder / ACTOR_FILE, "Erf"), (gru_reverse, folder / ENCODER_FILE, "GRU")):
        path = _with_node_changed(src, tmp_path / what, change)
        with pytest.raises(GraphError, match=rf"cannot run ONNX {what} node .*run this export with backend:=onnx"):
            NumpyGraph(path)
        with pytest.raises(GraphError) as e:
            NumpyGraph(path)
        assert "\n" not in str(e.value)


def test_operators_off_the_shipped_graphs_path_match_onnxruntime(tmp_path):
    """The operators' less used forms (a Slice with a negative step, integer Div, Squeeze and Unsqueeze on axes
    inputs, Gather of a vector, a GRU without linear_before_reset, MatMul, Sigmoid at large |x|) against onnxruntime."""
    ort = pytest.importorskip("onnxruntime")
    rng = np.random.default_rng(0)
    h, i_dim = 3, 4
    inits = [helper.make_tensor(name, TensorProto.FLOAT, arr.shape, arr.ravel()) for name, arr in (
        ("W", rng.standard_normal((1, 3 * h, i_dim)).astype(np.float32)),
        ("R", rng.standard_normal((1, 3 * h, h)).astype(np.float32)),
        ("B", rng.standard_normal((1, 6 * h)).astype(np.float32)),
        ("M", rng.standard_normal((i_dim, 5)).astype(np.float32)))]
    ints = {"starts": [-1], "ends": [-100], "axes": [1], "steps": [-2], "ax0": [0], "idx": [2, 0], "seven": [7],
            "two": [2]}
    inits += [helper.make_tensor(k, TensorProto.INT64, [len(v)], v) for k, v in ints.items()]
    nodes = [
        helper.make_node("Slice", ["x", "starts", "ends", "axes", "steps"], ["rev"]),
        helper.make_node("Unsqueeze", ["x", "ax0"], ["x3"]),
        helper.make_node("GRU", ["x3", "W", "R", "B"], ["y", "yh"], hidden_size=h, linear_before_reset=0),
        helper.make_node("Squeeze", ["yh", "ax0"], ["yh2"]),
        helper.make_node("Gather", ["x", "idx"], ["rows"], axis=1),
        helper.make_node("MatMul", ["x", "M"], ["mm"]),
        helper.make_node("Mul", ["mm", "mm"], ["mm2"]),
        helper.make_node("Sub", ["mm", "mm2"], ["far"]),  # down to about -1e5: exp(-x) overflows float32
        helper.make_node("Sigmoid", ["far"], ["sig"]),
        helper.make_node("Shape", ["x"], ["shape"]),
        helper.make_node("Mul", ["shape", "seven"], ["shape7"]),
        helper.make_node("Div", ["shape7", "two"], ["half"]),
    ]
    outs = ["rev", "yh2", "rows", "sig", "half", "y"]
    graph = helper.make_graph(nodes, "ops", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["n", i_dim])],
                              [onnx.ValueInfoProto(name=o) for o in outs], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / "ops.onnx"
    onnx.save(model, path)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    graph_np = NumpyGraph(path)
    for n in (1, 5, 1):  # a new shape, then the first again: each has its own plan
        x = (rng.standard_normal((n, i_dim)) * 20).astype(np.float32)
        want = sess.run(outs, {"x": x})
        got = graph_np.run(outs, {"x": x})
        for name, w, g in zip(outs, want, got):
            assert g.shape == w.shape and g.dtype == w.dtype, name
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6, err_msg=name)


def blocker(folder: Path, *modules: str) -> str:
    """A PYTHONPATH entry under which importing each of `modules` fails, as where it is not installed."""
    for m in modules:
        (folder / m).mkdir(parents=True)
        (folder / m / "__init__.py").write_text(f"raise ImportError('{m} is not installed (blocked by a test)')\n")
    return str(folder)


NODE_PROCESS = """
import json, sys
import numpy as np
import rclpy
from cogol_ros.learn import backends
from policy_node.belief_node import BeliefNode
from policy_node.policy_node import PolicyNode
from rclpy.parameter import Parameter
folder, backend = sys.argv[1], sys.argv[2]
rclpy.init()
params = [Parameter("agent", value=folder), Parameter("backend", value=backend)]
bn = BeliefNode(namespace="/numpy_imports", parameter_overrides=params)
pn = PolicyNode(namespace="/numpy_imports", parameter_overrides=params)
b = bn.policy.update_belief([1.0, 0.0])
a = pn.policy.act_from(np.zeros(3), [1.0, 0.0], b)
imported = [m for m in ("torch", "onnxruntime", "onnx") if m in sys.modules]
refused = None
try:  # after the look at sys.modules: where onnxruntime is installed, this imports it
    backends.load(folder, "onnx")
except ValueError as e:
    refused = str(e)
print(json.dumps({"backends": [bn.policy.backend, pn.policy.backend], "active": [bn.active, pn.active],
                  "action": a.tolist(), "refused": refused, "imported": imported}))
bn.destroy_node(); pn.destroy_node(); rclpy.try_shutdown()
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("backend,blocked", [("numpy", ()), ("auto", ("onnxruntime",))],
                         ids=["numpy", "auto-without-onnxruntime"])
def test_belief_and_policy_node_processes_on_numpy_import_neither_torch_nor_onnxruntime(exports, tmp_path, backend,
                                                                                        blocked):
    """A process that configures and activates a belief node and a policy node on the export with backend:=numpy
    (or auto where onnxruntime is not importable) acts as the checkpoint does, and torch, onnxruntime and onnx are
    never in its sys.modules; where onnxruntime does not import, backend:=onnx is refused naming backend:=numpy."""
    folder = exports["tracking_cogol"]
    path = [blocker(tmp_path / "block", *blocked)] if blocked else []
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*path, str(REPO)]), "ROS_DOMAIN_ID": str(os.getpid() % 90 + 5)}
    proc = subprocess.run([sys.executable, "-c", NODE_PROCESS, str(folder), backend], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=100)
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["backends"] == ["numpy", "numpy"] and got["active"] == [True, True]
    assert got["imported"] == []
    if blocked:
        assert "onnxruntime cannot be imported here" in got["refused"] and "backend:=numpy" in got["refused"]
    else:
        assert got["refused"] is None
    ref = Policy.load(ASSETS / "tracking_cogol.safetensors")
    want = ref.act_from(np.zeros(3), [1.0, 0.0], ref.update_belief([1.0, 0.0]))
    np.testing.assert_allclose(got["action"], want, rtol=0, atol=TOL)


@pytest.mark.timeout(60)
def test_belief_and_policy_nodes_with_backend_numpy_publish_the_exports_beliefs_and_actions(ros, exports):
    """The belief and policy nodes over DDS with agent:=EXPORT backend:=numpy: each published belief and action is
    `NumpyPolicy`'s on the same inputs (the same code: equal to 1e-12) and torch's to 1e-5; the nodes' diagnostics
    name the backend."""
    from policy_node.belief_node import BeliefNode
    from policy_node.policy_node import PolicyNode
    from test_policy_nodes import Driver, connect, params, reference_state, spin_until, step_inputs

    ctx, ex, add = ros
    ns, folder = f"/numpy_nodes_{os.getpid()}", str(exports["tracking_cogol"])
    bn = add(BeliefNode(context=ctx, namespace=ns, parameter_overrides=params(agent=folder, backend="numpy")))
    pn = add(PolicyNode(context=ctx, namespace=ns, parameter_overrides=params(agent=folder, backend="numpy",
                                                                              input_timeout=5.0)))
    drv = add(Driver(ctx, ns))
    connect(ex, drv, bn, pn)
    steps = step_inputs(np.random.default_rng(4), 6)
    for t, (angle, vel, c) in enumerate(steps):
        n = len(drv.actions)
        drv.situation(1_000_000_000 + 20_000_000 * t, "ep0", c)
        drv.state(1_000_000_000 + 20_000_000 * t, "ep0", angle, vel)
        assert spin_until(ex, lambda: len(drv.actions) > n), f"no action for step {t}"
    ref, torch_ref = NumpyPolicy.load(folder), Policy.load(ASSETS / "tracking_cogol.safetensors")
    for t, (angle, vel, c) in enumerate(steps):
        _, _, b = drv.beliefs[1_000_000_000 + 20_000_000 * t]
        np.testing.assert_allclose(b, ref.update_belief(c)[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(b, torch_ref.update_belief(c)[0], rtol=0, atol=TOL)
        s = reference_state(angle, vel)
        effort = drv.actions[t][3]
        np.testing.assert_allclose(effort, ref.act_from(s, c, b)[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(effort, torch_ref.act_from(s, c, b)[0], rtol=0, atol=TOL)
    assert spin_until(ex, lambda: drv.status("policy").get("backend") == drv.status("belief").get("backend")
                      == "numpy", 3.0), drv.diags[-2:]


@pytest.mark.timeout(240)
def test_lockstep_on_a_machine_without_onnxruntime_equals_offline_eval_on_numpy(exports, tmp_path, monkeypatch):
    """`cogol up EXPORT`'s stack where neither torch nor onnxruntime imports: the nodes' backend auto runs the export
    on numpy, the episode returns exactly what the offline evaluation of `NumpyPolicy` gets, with no safe action."""
    from cogol_bringup.stack import StackConfig, up
    from test_onnx_export import torch_blocker

    folder = exports["tracking_cogol"]
    block = [torch_blocker(tmp_path / "no-torch"), blocker(tmp_path / "no-ort", "onnxruntime")]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [*block, os.environ.get("PYTHONPATH")])))
    cfg = StackConfig(str(folder), z=[3.0], seed=5, episodes=1, domain_id=random.SystemRandom().randint(1, 100),
                      namespace=f"/numpy_stack_{os.getpid()}", action_timeout=10.0, input_timeout=5.0)
    result = up(cfg, log=print, timeout=200)
    assert result["exit_codes"]["sim_node"] == 0 and len(result["returns"]) == 1
    assert result["episodes"][0]["safe_actions"] == 0
    offline = evaluate_policy(NumpyPolicy.load(folder), "tracking", [[3.0]], episodes=1, seed=5)
    assert result["returns"][0] == pytest.approx(offline["per_z"][0]["mean"], abs=1e-9)


@pytest.mark.timeout(180)
def test_other_network_shapes_and_no_observation_normaliser_run_as_on_torch(tmp_path):
    """A checkpoint unlike the shipped ones (cogol-no-offdyn, three hidden layers of odd widths, no observation
    normaliser, a 3-d latent and a 10-unit GRU): its export on numpy within 1e-5 of torch on the exporter's own probe
    inputs (streamed beliefs over 64 steps, actions far outside the training scale too)."""
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    cfg = TrainConfig(env="tracking", algo="cogol-no-offdyn", total_steps=300, num_envs=2, learning_starts=200,
                      vae_pretrain_steps=5, vae_updates_per_episode=2,
                      sac=SACConfig(hidden=(12, 8, 6), batch_size=16, normalize_obs=False),
                      vae={"situation_dim": 2, "latent_dim": 3, "hidden": 10})
    ckpt = Trainer(cfg, tmp_path / "run").run(progress=False, tensorboard=False)
    folder = onnx_export.export(ckpt, tmp_path / "export").paths["actor"].parent
    torch_policy, numpy_policy = Policy.load(ckpt), NumpyPolicy.load(folder)
    assert numpy_policy.belief_dim == 6 and torch_policy.meta["config"]["sac"]["normalize_obs"] is False
    diffs = onnx_export.compare(torch_policy, numpy_policy,
                                *onnx_export._probe_inputs(torch_policy, np.random.default_rng(3)))
    assert set(diffs) == {"belief", "action"} and max(diffs.values()) <= TOL, diffs
