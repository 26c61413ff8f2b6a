"""Train one run of a committed protocol again, with exactly its config, and compare its evaluation with the
committed row.

The protocol's config comes from the protocol as written (`lab.reproduce.experiments.protocol`), its KL weight
from its `kl_choice` and each algorithm's settings from the committed tuning result (tuning/tuning.json, read,
not re-run), as `lab.reproduce.tuning.tuned_protocol` makes them; the training config must equal the one stored
in the committed run result (run_results/<env>/<algo>_s<seed>.json) or nothing trains. The run trains as a
protocol re-run trains a missing run (`lab.reproduce.runs.train_and_eval_group`, the seed alone: a group of
one), into OUT/runs/<env>/<algo>_s<seed>/, with its evaluation stored in OUT/run_results/ and the comparison
with the committed row in OUT/retrain_<algo>_s<seed>.json (run again, a finished run is scored again, not
retrained). Inventory's report also scores the protocol's tuned EWMA rule file on the data written here against
its committed row: a zero there says the env, the evaluation draws and the data are the committed ones.

    python lab/scripts/retrain_run.py tracking confirmatory cogol 3 --out lab/runs/retrain/tracking
    python lab/scripts/retrain_run.py inventory 6-confirmatory cogol 4 --out lab/runs/retrain/inventory

Inventory: the run's data are written into OUT as `cogol reproduce inventory` writes them (the CSV history, its
known half with the test patterns' sequences as COGOL's offline data), its env set-up is the committed result's
(the residual's forecast smoothing and base cover), and it is scored as that command scores a run (profit per
pattern, deterministic actions), against the committed result's row.

The protocols trained their seeds as one batched model (`Protocol.batch_seeds`); a seed trained alone equals
its batched run up to the rounding of the batched kernels (tests/test_batched.py), which training amplifies, so
the comparison says by how much the returns differ rather than assuming they are equal.
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def committed_protocol(name: str, version: str, figures: Path):
    """The protocol's runs' config as its committed result trained them: KL by its rule, tuning by tuning.json."""
    from lab.reproduce.experiments import protocol
    from lab.reproduce.tuning import _merged, chosen_kl

    exp = protocol(name, version)
    exp = exp[0] if isinstance(exp, tuple) else exp
    if exp.kl_choice is not None:
        kl, over = chosen_kl(exp.kl_choice), dict(exp.train_overrides)
        if "vae" in over:
            over["vae"] = {**over["vae"], "kl_weight": kl}
        exp = replace(exp, kl_weight=kl, train_overrides=over)
    if exp.tuning is not None:
        tuned = json.loads((figures / "tuning" / "tuning.json").read_text())
        exp = replace(exp, per_algo={a: _merged(exp.per_algo.get(a, {}), tuned["overrides"][a]) for a in exp.algos})
    return exp


def inventory_data(exp, figures: Path, out: Path):
    """Write the inventory run's data into `out` as `run_inventory` does; returns (exp with them, held-out
    history)."""
    from lab.reproduce.inventory import split_history, write_history, write_offline

    result = json.loads((figures / "inventory.json").read_text())
    exp.env_kwargs.update(result["protocol"]["env_kwargs"])
    out.mkdir(parents=True, exist_ok=True)
    known, held_out = split_history(write_history(out, exp), exp)
    exp.cogol_offline = str(write_offline(out, exp, known))
    return exp, held_out


def inventory_rows(exp, policy: str, held_out) -> dict[str, float]:
    """Profit per pattern of a policy file, as `run_inventory` scores a run (its `rows`)."""
    from cogol_ros.envs import get_spec
    from lab.reproduce.inventory import _policy_act, evaluate_all

    spec = get_spec("inventory", **exp.env_kwargs)
    patterns = {z_key(z): z for name in ("train", "test") for z in spec.z_set(name)}
    rows = evaluate_all(_policy_act(policy), patterns, held_out, exp)
    return {k: v["profit"] for k, v in rows.items()}


def rule_row_difference(exp, figures: Path, held_out, rule: str = "ewma-order-up-to") -> float:
    """Largest difference per pattern between a tuned rule's committed row and the same rule file scored here on the
    data written here: 0 says the env, the evaluation draws and the regenerated history are the committed ones, so
    a difference of the retrained run is its training's."""
    from cogol_ros.inventory.rules import load_rule
    from lab.reproduce.inventory import rule_env_kwargs, rules_folder

    result = json.loads((figures / "inventory.json").read_text())
    ewma = load_rule(rules_folder(result, figures / "inventory.json") / f"{rule}.json")
    from cogol_ros.envs import get_spec
    from lab.reproduce.inventory import evaluate_all

    spec = get_spec("inventory", **exp.env_kwargs)
    patterns = {z_key(z): z for name in ("train", "test") for z in spec.z_set(name)}
    rows = evaluate_all(ewma.with_streams, patterns, held_out, exp, rule_env_kwargs(exp))
    return max(abs(rows[k]["profit"] - result["table"][rule][k]["profit"]) for k in rows)


def compare(mine: dict[str, float], theirs: dict[str, float], test_z: list[str]) -> dict:
    diff = {z: mine[z] - theirs[z] for z in theirs}
    pooled = (float(np.mean([mine[z] for z in test_z])), float(np.mean([theirs[z] for z in test_z])))
    return {"equal": mine == theirs, "per_z_retrained": mine, "per_z_committed": theirs, "per_z_difference": diff,
            "max_abs_difference": max(abs(v) for v in diff.values()),
            "pooled_test_retrained": pooled[0], "pooled_test_committed": pooled[1],
            "pooled_test_difference": pooled[0] - pooled[1]}


def z_key(z) -> str:
    from lab.reproduce.runs import z_key as key

    return key(z)


def main(argv=None) -> int:
    from lab.reproduce.runs import _eval_settings, _same_config, runs_folder, train_and_eval_group, train_config

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("experiment")
    p.add_argument("protocol")
    p.add_argument("algo")
    p.add_argument("seed", type=int)
    p.add_argument("--results", default=None, help="the committed protocol folder (default lab/results/EXP/PROTOCOL)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    figures = Path(a.results) if a.results else ROOT / "lab/results" / a.experiment / a.protocol
    exp = committed_protocol(a.experiment, a.protocol, figures)
    out = Path(a.out).resolve()
    held_out = None
    if a.experiment == "inventory":
        exp, held_out = inventory_data(exp, figures, out)
    d = asdict(exp)
    committed = json.loads((figures / "run_results" / exp.env / f"{a.algo}_s{a.seed}.json").read_text())
    cfg = train_config(a.algo, a.seed, d)
    if not _same_config(cfg, committed["config"]) or committed["eval"] != _eval_settings(d):
        raise SystemExit(f"the protocol's config of {a.algo} seed {a.seed} is not the committed run's; nothing trained")
    res = train_and_eval_group((a.algo, (a.seed,), d, str(runs_folder(out, exp.env))))[0]
    result = json.loads((figures / f"{a.experiment}.json").read_text())
    if a.experiment == "inventory":  # scored by profit per pattern, as the result's runs are
        row = next(r for r in result["runs"] if r["algo"] == a.algo and r["seed"] == a.seed)
        mine, theirs = inventory_rows(exp, res["policy"], held_out), {k: v["profit"] for k, v in row["rows"].items()}
        keys = result["test_patterns"]
        checks = {"ewma_rule_row_max_abs_difference": rule_row_difference(exp, figures, held_out)}
    else:
        mine, theirs, keys = res["per_z"], committed["result"]["per_z"], result["test_z"]
        checks = {}
    if not res["trained_now"]:  # a finished run in OUT is scored again, not retrained: keep its first report's time
        old = out / f"retrain_{a.algo}_s{a.seed}.json"
        res["train_seconds"] = json.loads(old.read_text())["train_seconds"] if old.is_file() else res["train_seconds"]
    report = {"experiment": a.experiment, "protocol": a.protocol, "algo": a.algo, "seed": a.seed,
              "committed": str(figures.relative_to(ROOT) if figures.is_relative_to(ROOT) else figures),
              "train_seconds": res["train_seconds"], "trained_alone": True,
              "policy": str(Path(res["policy"]).relative_to(ROOT)) if Path(res["policy"]).is_relative_to(ROOT)
              else res["policy"], **compare(mine, theirs, keys), **checks}
    (out / f"retrain_{a.algo}_s{a.seed}.json").write_text(json.dumps(report, indent=1))
    print(json.dumps({k: v for k, v in report.items() if not k.startswith("per_z")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
