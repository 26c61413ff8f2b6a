"""Choose, train and ship the demo's Tracking-1D checkpoints by the rule fixed in docs/checkpoints.md.

Rule: for each shipped algorithm (cogol, situational), the median seed of the tracking protocol ranked by its
pooled test return in docs/figures/tracking.json (the 3rd of 5). The seed is trained again with the protocol's
exact config (`cogol_ros.reproduce.runs.train_config`; a finished run in --runs is reused), its evaluation must
equal the protocol's recorded per-seed returns exactly, and it is copied to cogol_ros/assets/ together with
tracking_selection.json: the rule, the ranking and the multi-seed paired comparison the demo prints.

    python scripts/ship_checkpoints.py [--runs runs/ship]
"""
from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ALGOS = ("cogol", "situational")


def ranking(result: dict, algo: str) -> list[tuple[int, float]]:
    """(seed, pooled test return) of `algo`, worst first."""
    rows = [(r["seed"], float(np.mean([r["per_z"][z] for z in result["test_z"]]))) for r in result["runs"]
            if r["algo"] == algo]
    return sorted(rows, key=lambda sr: sr[1])


def main() -> int:
    from cogol_ros.envs import get_spec
    from cogol_ros.evaluate import evaluate_policy
    from cogol_ros.policy import Policy
    from cogol_ros.reproduce.runs import _finished, train_config, z_key
    from cogol_ros.reproduce.tracking import TrackingExperiment
    from cogol_ros.trainer import Trainer

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs/ship")
    p.add_argument("--result", default=str(ROOT / "docs/figures/tracking.json"))
    a = p.parse_args()
    result = json.loads(Path(a.result).read_text())
    exp = TrackingExperiment(**{k: tuple(v) if isinstance(v, list) else v for k, v in result["protocol"].items()})
    selection = {"rule": "median seed of the tracking protocol by pooled test return (rank 3 of 5, worst first)",
                 "result": "docs/figures/tracking.json", "z_test": result["test_z"], "algos": {},
                 "paired": {k: v for k, v in result["summary"]["paired"]["cogol-situational"].items()
                            if k in result["test_z"]},
                 "paired_pooled_test": result["summary"]["paired_pooled"]["cogol-situational"]["test"],
                 "seeds": result["summary"]["seeds"]}
    for algo in ALGOS:
        ranked = ranking(result, algo)
        seed = ranked[len(ranked) // 2][0]
        cfg = train_config(algo, seed, asdict(exp))
        run = Path(a.runs) / f"{algo}_s{seed}"
        if not _finished(cfg, run):
            Trainer(cfg, run).run(progress=True, tensorboard=False)
        policy, spec, per_z = Policy.load(run / "policy.safetensors"), get_spec("tracking"), {}
        for name in exp.eval_sets:
            res = evaluate_policy(policy, "tracking", spec.z_set(name), episodes=exp.eval_episodes, seed=exp.eval_seed)
            per_z.update({z_key(r["z"]): r["mean"] for r in res["per_z"]})
        want = next(r["per_z"] for r in result["runs"] if r["algo"] == algo and r["seed"] == seed)
        if per_z != want:
            raise SystemExit(f"{algo} seed {seed}: retrained returns {per_z} differ from the protocol's {want}")
        shutil.copyfile(run / "policy.safetensors", ROOT / f"cogol_ros/assets/tracking_{algo}.safetensors")
        selection["algos"][algo] = {"seed": seed, "rank": f"{len(ranked) // 2 + 1} of {len(ranked)} (worst first)",
                                    "pooled_test_return": dict(ranked)[seed],
                                    "ranking": [{"seed": s, "pooled_test_return": v} for s, v in ranked],
                                    "per_z": per_z}
        print(f"{algo}: seed {seed} (rank {len(ranked) // 2 + 1} of {len(ranked)}), returns equal the protocol's")
    (ROOT / "cogol_ros/assets/tracking_selection.json").write_text(json.dumps(selection, indent=1))
    print("wrote cogol_ros/assets/tracking_{cogol,situational}.safetensors and tracking_selection.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
