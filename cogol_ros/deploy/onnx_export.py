"""`cogol export CKPT --out DIR`: a policy checkpoint as ONNX graphs, for nodes and robots without torch.

Robot stacks deploy policies as ONNX (ros2_control's policy controllers, Isaac ROS). Two graphs, each with
its normaliser inside, so a consumer feeds the contract's raw values and gets the contract's action:

* `encoder_step.onnx` (inputs with a belief): `situation` (n, dc) and `hidden` (n, H + dc + 1; zeros at an
  episode start) -> `belief` (n, 2 dz: posterior mean, then variance) and `hidden_next`. One step of the
  VAE's streaming encoder (`ContextVAE.step`, what the belief node runs per situation message).
* `actor.onnx`: `agent_input` (n, dim), the parts in the checkpoint's `AgentInput` order -> `action`
  (n, da) in action units, clipped into the bounds (`DeterministicActor`).

Each file's metadata (ONNX metadata_props) holds, as JSON: `cogol.meta` (the checkpoint's description:
env, layouts, names, bounds, config), `cogol.io` (every input and output with its channel names and the
contract topic it comes from or goes to), `cogol.normalizer` (the statistics the graph applies, and how),
`cogol.source_sha256` (of the checkpoint), `cogol.layout` (the env's message layout, `contract.Layout.to_dict`:
what a node on the export parses and checks messages with, so it needs neither the env's module nor MuJoCo nor
gymnasium). `cogol_ros.learn.onnx_policy.OnnxPolicy` runs an export.

The legacy TorchScript exporter (`dynamo=False`) traces these small modules without onnxscript. After
writing, each graph is run by onnxruntime on probe inputs and compared with torch; a difference above
`TOLERANCE` is an ExportError, so an export that is written is one that acts as its checkpoint.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.learn.onnx_policy import (ACTOR_FILE, ENCODER_FILE, FORMAT, FORMAT_VERSION, ExportError, OnnxPolicy,
                                         file_sha256)

OPSET = 17
TOLERANCE = 1e-5
"""Largest |onnxruntime - torch| allowed on the probe inputs (actions and beliefs)."""
PROBE_STREAMS, PROBE_STEPS = 32, 64


@dataclass
class ExportResult:
    """What `export` wrote and how close the graphs came to torch on the probe inputs."""

    paths: dict[str, Path]
    max_abs_diff: dict[str, float]
    removed: list[Path] = field(default_factory=list)


def _modules(policy):
    """(actor, encoder step or None) as traceable torch modules of a loaded `Policy`."""
    from cogol_ros.learn.belief import EncoderStep

    return policy.actor, (EncoderStep(policy.vae).eval() if policy.uses_belief else None)


def _onnx_bytes(module, args: tuple, inputs: list[str], outputs: list[str]) -> bytes:
    import torch

    buf = io.BytesIO()
    axes = {n: {0: "n"} for n in inputs + outputs}
    with warnings.catch_warnings():  # the tracer's notes on the modules' Python input checks (constant here)
        warnings.simplefilter("ignore")
        with torch.no_grad():
            torch.onnx.export(module, args, buf, dynamo=False, input_names=inputs, output_names=outputs,
                              dynamic_axes=axes, opset_version=OPSET)
    return buf.getvalue()


def _with_metadata(data: bytes, props: dict[str, str], doc: str) -> bytes:
    import onnx

    model = onnx.load_from_string(data)
    model.producer_name = "cogol-ros"
    from cogol_ros import __version__

    model.producer_version = __version__
    model.doc_string = doc
    del model.metadata_props[:]
    for k, v in props.items():
        model.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(model)
    return model.SerializeToString()


def _normalizer_doc(policy) -> dict[str, Any]:
    """The statistics each graph applies to its raw input, as JSON."""
    norm = policy.actor.normalizer
    if hasattr(norm, "mean"):
        actor = {"kind": "running", "mean": norm.mean.tolist(), "var": norm.var.tolist(), "eps": norm.eps,
                 "clip": norm.clip, "count": float(norm.count),
                 "applied": "in the graph: clip((x - mean) / sqrt(var + eps), -clip, clip) per channel"}
    else:
        actor = {"kind": "identity", "applied": "none (trained with normalize_obs false)"}
    out = {"actor": actor}
    if policy.uses_belief:
        c_mean, c_std, d_mean, d_std = (t.tolist() for t in policy.vae.normalizer())
        out["encoder_step"] = {"c_mean": c_mean, "c_std": c_std, "delta_mean": d_mean, "delta_std": d_std,
                               "applied": "in the graph: GRU features ((c - c_mean) / c_std, "
                                          "(c - c_prev - delta_mean) / delta_std * has_prev, has_prev)"}
    return out


def _io_doc(policy) -> dict[str, dict[str, Any]]:
    """Per graph: its inputs and outputs with shapes, channel names and contract topics."""
    from cogol_ros.deploy.contract import belief_names, layout

    meta, lay_in = policy.meta, policy.input
    lay = layout(meta["env"], **meta.get("env_kwargs", {}))
    actor = {"inputs": {"agent_input": {"shape": ["n", lay_in.dim], "channels": lay_in.names,
                                        "parts": {p.name: [p.start, p.stop] for p in lay_in.parts},
                                        "topics": list(lay_in.topics)}},
             "outputs": {"action": {"shape": ["n", policy.action_dim], "channels": list(meta["action_names"]),
                                    "joints": list(lay.action_joints), "topic": "action",
                                    "low": list(meta["action_low"]), "high": list(meta["action_high"])}}}
    out = {"actor": actor}
    if policy.uses_belief:
        cfg, vae = policy.vae.config, policy.vae
        hidden = {"shape": ["n", vae.state_dim], "initial": "zeros (an episode start)",
                  "parts": {"gru": [0, cfg.hidden], "previous_situation": [cfg.hidden, cfg.hidden + cfg.situation_dim],
                            "has_previous": [cfg.hidden + cfg.situation_dim, vae.state_dim]}}
        out["encoder_step"] = {
            "inputs": {"situation": {"shape": ["n", cfg.situation_dim], "channels": list(meta["situation_names"]),
                                     "topic": "situation"}, "hidden": hidden},
            "outputs": {"belief": {"shape": ["n", vae.belief_dim], "channels": belief_names(vae.belief_dim),
                                   "topic": "belief"}, "hidden_next": hidden},
            "hidden_dim": vae.state_dim}
    return out


def _probe_inputs(policy, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Situation sequences (streams, steps, dc) and actor inputs (k, dim) on the scale the networks saw
    (the fitted normalisers' mean and spread), plus a few far outside it (clipping, saturation)."""
    dim = policy.input.dim
    norm = policy.actor.normalizer
    mean = norm.mean.numpy() if hasattr(norm, "mean") else np.zeros(dim)
    std = np.sqrt(norm.var.numpy()) if hasattr(norm, "var") else np.ones(dim)
    x = mean + std * rng.standard_normal((PROBE_STREAMS * 4, dim)) * np.r_[np.ones(PROBE_STREAMS * 3),
                                                                         np.full(PROBE_STREAMS, 20.0)][:, None]
    c = np.zeros((PROBE_STREAMS, PROBE_STEPS, len(policy.meta["situation_names"])))
    if policy.uses_belief:
        c_mean, c_std, d_mean, d_std = (t.numpy() for t in policy.vae.normalizer())
        walk = np.cumsum(d_mean + d_std * rng.standard_normal(c.shape), axis=1)
        c = c_mean + c_std * rng.standard_normal((PROBE_STREAMS, 1, c.shape[2])) + walk
    return c, x


def compare(torch_policy, onnx_policy: OnnxPolicy, situations: np.ndarray, inputs: np.ndarray) -> dict[str, float]:
    """Max |onnx - torch| of beliefs over situation sequences (streams, steps, dc) streamed step by step,
    and of actions on actor inputs (k, dim) split into the input's parts."""
    out = {}
    if torch_policy.uses_belief:
        streams = situations.shape[0]
        tp, op = torch_policy.with_streams(streams), onnx_policy.with_streams(streams)
        tp.reset()
        op.reset()
        out["belief"] = max(float(np.abs(op.update_belief(c) - tp.update_belief(c)).max())
                            for c in situations.transpose(1, 0, 2))
    parts = torch_policy.input.split(inputs)
    out["action"] = float(np.abs(onnx_policy.act_from(**parts) - torch_policy.act_from(**parts)).max())
    return out


def export(checkpoint: str | Path, out_dir: str | Path, seed: int = 0) -> ExportResult:
    """Write the checkpoint's graphs into `out_dir` (created; earlier graphs of these names replaced) and
    check them against torch on probe inputs (seeded by `seed`)."""
    import torch

    from cogol_ros.learn import checkpoint as ckpt
    from cogol_ros.learn.policy import Policy

    checkpoint = Path(checkpoint)
    if checkpoint.suffix == ".json":
        raise ExportError(f"{checkpoint}: a classical rule file has no network to export; the policy node runs "
                          f"it as it is (agent:=FILE)")
    policy = Policy.load(checkpoint)
    if not policy.input.deployable:
        raise ExportError(f"{checkpoint}: a {policy.algo!r} policy acts on z, which no topic carries: not deployable")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    from cogol_ros.deploy.contract import layout

    msg_layout = layout(policy.meta["env"], **policy.meta.get("env_kwargs", {}))
    base = {"cogol.format": FORMAT, "cogol.format_version": str(FORMAT_VERSION),
            "cogol.meta": json.dumps(policy.meta), "cogol.source_sha256": file_sha256(checkpoint),
            "cogol.source": checkpoint.name, "cogol.layout": json.dumps(msg_layout.to_dict())}
    io_doc, norm_doc = _io_doc(policy), _normalizer_doc(policy)
    actor, encoder = _modules(policy)
    graphs = {"actor": (actor, (torch.zeros(1, policy.input.dim),), ["agent_input"], ["action"],
                        "cogol-ros actor: agent_input (raw, AgentInput order) -> action (action units)")}
    if encoder is not None:
        graphs["encoder_step"] = (encoder, (torch.zeros(1, policy.vae.config.situation_dim),
                                            policy.vae.initial_hidden(1)), ["situation", "hidden"],
                                  ["belief", "hidden_next"],
                                  "cogol-ros encoder step: situation c_t (raw) + hidden -> belief b_t + hidden")
    files = {"actor": out / ACTOR_FILE, "encoder_step": out / ENCODER_FILE}
    with tempfile.TemporaryDirectory(prefix=".export-", dir=out) as tmp:  # checked before it replaces anything
        for kind, (module, args, inputs, outputs, doc) in graphs.items():
            props = {**base, "cogol.graph": kind, "cogol.io": json.dumps(io_doc[kind]),
                     "cogol.normalizer": json.dumps(norm_doc[kind])}
            data = _with_metadata(_onnx_bytes(module, args, inputs, outputs), props, doc)
            ckpt.atomic_write_bytes(Path(tmp) / files[kind].name, data)
        diffs = compare(policy, OnnxPolicy.load(tmp), *_probe_inputs(policy, np.random.default_rng(seed)))
        bad = {k: v for k, v in diffs.items() if not v <= TOLERANCE}
        if bad:
            raise ExportError(f"{checkpoint}: the exported graphs differ from torch by {bad} "
                              f"(tolerance {TOLERANCE:g}); nothing was written")
        for kind in graphs:
            os.replace(Path(tmp) / files[kind].name, files[kind])
    removed = []
    if encoder is None and files["encoder_step"].exists():  # a stale graph of another checkpoint
        files["encoder_step"].unlink()
        removed.append(files["encoder_step"])
    return ExportResult({k: files[k] for k in graphs}, diffs, removed)
