"""Choose, train and ship the demo's Tracking-1D checkpoints by the rule fixed in docs/checkpoints.md.

Rule: for each shipped algorithm (cogol, situational), the median seed of the tracking protocol ranked by its
pooled test return in docs/figures/tracking.json (the 3rd of 5). The seed is trained again with the protocol's
exact config (`cogol_ros.reproduce.runs.train_config`; a finished run in --runs is reused), its evaluation must
equal the protocol's recorded per-seed returns exactly, and it is copied to cogol_ros/assets/ together with
tracking_selection.json: the rule, the ranking and the multi-seed paired comparison the demo prints.

    python scripts/ship_checkpoints.py [--runs runs/ship]

Inventory (`--inventory`), the rule fixed before the 5-seed result was looked at: the COGOL run of
`cogol reproduce inventory` with the median pooled test profit (mean over the result's `test_patterns`,
the 3rd of 5, worst first) in docs/figures/inventory.json. Its docs/figures/runs/inventory/cogol_s<seed>/
policy.safetensors (the run the result evaluated, not a retrain) is copied to
cogol_ros/assets/inventory_cogol.safetensors, the protocol's tuned EWMA order-up-to rule
(docs/figures/rules/ewma-order-up-to.json) to cogol_ros/assets/inventory_ewma.json, and
inventory_selection.json gets the rule, seed, rank, ranking and the summary's paired comparisons.

    python scripts/ship_checkpoints.py --inventory [--result docs/figures/inventory.json]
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


def inventory_ranking(result: dict, algo: str = "cogol") -> list[tuple[int, float]]:
    """(seed, pooled test profit: the mean over the result's test patterns) of `algo`'s runs, worst first."""
    keys = result["test_patterns"]
    rows = [(r["seed"], float(np.mean([r["rows"][k]["profit"] for k in keys]))) for r in result["runs"]
            if r["algo"] == algo]
    return sorted(rows, key=lambda sr: sr[1])


INVENTORY_RULE = ("median seed of the inventory protocol's cogol runs by pooled test profit (the mean over the "
                  "result's test patterns; rank 3 of 5, worst first)")


def _shown(path: Path) -> str:
    """A path as the selection record names it: relative to the checkout where it lies inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def select_inventory(result: dict, figures: Path) -> tuple[dict, Path, Path]:
    """The selection record (`inventory_selection.json`), the chosen run's policy file and the EWMA rule file.
    SystemExit when the result is not the 5-seed protocol's (no summary, too few seeds, missing files)."""
    from cogol_ros.policy import Policy
    from cogol_ros.envs.inventory import COVER_KWARGS
    from cogol_ros.rules import load_rule, make_rule

    summary = result.get("summary")
    if result.get("experiment") != "inventory" or not summary or "paired" not in summary:
        raise SystemExit("the inventory result has no summary (not the 5-seed protocol's inventory.json)")
    ranked = inventory_ranking(result)
    if len(ranked) < 3:
        raise SystemExit(f"the inventory result has {len(ranked)} cogol runs; the rule needs the protocol's 5")
    pos = len(ranked) // 2
    seed, profit = ranked[pos]
    policy = figures / "runs" / "inventory" / f"cogol_s{seed}" / "policy.safetensors"
    rule = figures / "rules" / "ewma-order-up-to.json"
    for path in (policy, rule):
        if not path.is_file():
            raise SystemExit(f"{path} is missing")
    loaded = Policy.load(policy)
    want = dict(result["protocol"]["env_kwargs"])
    if loaded.algo != "cogol" or dict(loaded.meta.get("env_kwargs", {})) != want:
        raise SystemExit(f"{policy}: a {loaded.algo!r} policy with env_kwargs {loaded.meta.get('env_kwargs')}, "
                         f"not the protocol's cogol with {want}")
    ewma = load_rule(rule)
    def sizes(kw):
        return {k: v for k, v in kw.items() if k != "action" and k not in COVER_KWARGS}
    if sizes(ewma.env_kwargs) != sizes(want):
        raise SystemExit(f"{rule}: env_kwargs {ewma.env_kwargs} are not the protocol's {want} (action aside)")
    # the rules act in units; the shipped rule acts in the checkpoint's action (the same targets, written as the
    # agent's action: days of cover, capped at the action's top), so one sim runs either
    ewma = make_rule(ewma.name, ewma.params, {**ewma.env_kwargs, **want}, info=ewma.info)
    pooled = summary["pooled_test_profit"]
    selection = {
        "rule": INVENTORY_RULE, "result": _shown(figures / "inventory.json"), "test_patterns": result["test_patterns"],
        "env_kwargs": want, "seed": seed, "rank": f"{pos + 1} of {len(ranked)} (worst first)",
        "pooled_test_profit": profit, "ranking": [{"seed": s, "pooled_test_profit": v} for s, v in ranked],
        "seeds": summary["seeds"], "pooled_test_profit_by_method": pooled,
        "paired": {name: {k: v for k, v in pair.items() if k != "per_pattern"}
                   for name, pair in summary["paired"].items()},
        "aims": summary.get("aims", {}),
        "ewma_rule": {"file": _shown(rule), "params": ewma.meta["params"],
                      "info": ewma.meta["info"]},
    }
    return selection, policy, ewma


def ship_inventory(result_path: Path) -> int:
    from cogol_ros.rules import save_rule

    result = json.loads(result_path.read_text())
    selection, policy, rule = select_inventory(result, result_path.parent)
    assets = ROOT / "cogol_ros/assets"
    shutil.copyfile(policy, assets / "inventory_cogol.safetensors")
    save_rule(rule, assets / "inventory_ewma.json")
    (assets / "inventory_selection.json").write_text(json.dumps(selection, indent=1))
    print(f"cogol: seed {selection['seed']} (rank {selection['rank']}), pooled test profit "
          f"{selection['pooled_test_profit']:.2f}; wrote cogol_ros/assets/inventory_cogol.safetensors, "
          "inventory_ewma.json and inventory_selection.json")
    return 0


def main() -> int:
    from cogol_ros.envs import get_spec
    from cogol_ros.evaluate import evaluate_policy
    from cogol_ros.policy import Policy
    from cogol_ros.reproduce.runs import _finished, train_config, z_key
    from cogol_ros.reproduce.tracking import TrackingExperiment
    from cogol_ros.trainer import Trainer

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="runs/ship")
    p.add_argument("--result", default=None,
                   help="the protocol's result (default docs/figures/tracking.json, or inventory.json with --inventory)")
    p.add_argument("--inventory", action="store_true",
                   help="ship the inventory COGOL checkpoint and EWMA rule by the inventory rule (no training)")
    a = p.parse_args()
    if a.inventory:
        return ship_inventory(Path(a.result or ROOT / "docs/figures/inventory.json"))
    a.result = a.result or str(ROOT / "docs/figures/tracking.json")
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
