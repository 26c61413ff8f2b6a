"""Why the rollout learner (`cogol_ros.learn.rollout_pi`) does not work yet: two checks on the training distribution,
with no benchmark instance involved.

  clone   the order network trained on the teacher's own orders (clean labels, no rollouts): its accuracy on
          those states and its cost per period when it acts, against the teacher's on the same problems
  labels  two iterations with soft and with argmin labels (`RolloutPIConfig.labels`): iteration 1's cost per
          period (the network trained on iteration 0's labels, acting) against the teacher's at iteration 0

    PYTHONPATH=. .venv/bin/python scripts/rollout_check.py [--checks clone,labels] [--out docs/figures/lost-sales-learned/rollout-check]

Writes rollout_check.json (one entry per check run; a check already in the file is kept, not rerun).
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from cogol_ros.learn.rollout_pi import (NetPolicy, OrderNet, RolloutPIConfig, Teacher, belief, collect, features, fit,
                                        train_rollout_pi)

CLONE = {"states_per_iteration": 6400, "envs": 128, "iterations": 1}
LABELS = {"states_per_iteration": 3200, "envs": 128, "iterations": 2}


def clone_check(belief_path: Path, fields: dict | None = None) -> dict:
    """`fields`: RolloutPIConfig fields (default CLONE; a test gives a tiny set)."""
    fields = CLONE if fields is None else fields
    cfg = RolloutPIConfig(**fields)
    vae = belief(cfg, belief_path)
    teacher = Teacher(cfg.teacher_cap_sd)
    snaps = collect(teacher, cfg, vae, np.random.default_rng(0))
    x, y = features(snaps.state(), snaps.c, snaps.belief), np.minimum(teacher.orders(snaps), cfg.max_order)
    target = np.zeros((len(y), cfg.max_order + 1), dtype=np.float32)
    target[np.arange(len(y)), y] = 1.0
    net = OrderNet(x.shape[1], cfg.max_order, cfg.hidden)
    loss = fit(net, x, target, cfg, torch.Generator().manual_seed(0))
    with torch.inference_mode():
        pred = net(torch.from_numpy(x)).argmax(-1).numpy()
    net_run = collect(NetPolicy(net, cfg.max_order), cfg, vae, np.random.default_rng(1))
    teacher_run = collect(teacher, cfg, vae, np.random.default_rng(1))
    onhand = net_run.plant.onhand
    return {"config": fields, "teacher_cost_per_period": teacher_run.collect_cost,
            "clone_cost_per_period": net_run.collect_cost, "clone_loss": loss,
            "train_accuracy": float((pred == y).mean()), "train_mean_abs_error": float(np.abs(pred - y).mean()),
            "teacher_mean_order": float(y.mean()),
            "clone_states_max_onhand": float(np.max(onhand)),
            "teacher_states_max_onhand": float(np.max(snaps.plant.onhand))}


def labels_check(belief_path: Path, fields: dict | None = None) -> dict:
    """`fields`: RolloutPIConfig fields (default LABELS, two iterations)."""
    fields = LABELS if fields is None else fields
    out = {}
    for kind in ("soft", "argmin"):
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copy(belief_path, Path(tmp) / "belief.safetensors")
            cfg = RolloutPIConfig(**{**fields, "labels": kind})
            train_rollout_pi(cfg, tmp, progress=False)
            hist = json.loads((Path(tmp) / "train.json").read_text())["history"]
        it = {h["iteration"]: h for h in hist if h["iteration"] >= 0}
        out[kind] = {"teacher_cost_per_period": it[0]["collect_cost_per_period"],
                     "iteration1_cost_per_period": it[1]["collect_cost_per_period"],
                     "loss": [it[0]["loss"], it[1]["loss"]]}
    return {"config": fields, **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checks", default="clone,labels")
    ap.add_argument("--out", default="docs/figures/lost-sales-learned/rollout-check")
    ap.add_argument("--belief", default="docs/figures/lost-sales-learned/lyu16-learned/runs/rollout-pi/seed0/"
                                        "belief.safetensors",
                    help="a trained belief of the default distribution (trained and saved there when missing)")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "rollout_check.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    checks = {"clone": clone_check, "labels": labels_check}
    for name in [c.strip() for c in a.checks.split(",") if c.strip()]:
        if name not in checks:
            ap.error(f"--checks: {name!r} is none of {', '.join(checks)}")
        if name not in result:
            result[name] = checks[name](Path(a.belief))
            path.write_text(json.dumps(result, indent=1))
        print(name, json.dumps(result[name]), flush=True)


if __name__ == "__main__":
    main()
