"""Choose, train and ship the demo's Tracking-1D checkpoints by the rule fixed in docs/checkpoints.md.

Rule: for each shipped algorithm (cogol, situational), the median seed of the tracking protocol ranked by its
pooled test return in its result (default the headline, lab/results/tracking/confirmatory/tracking.json; rank
n // 2 + 1 of n, worst first: the 3rd of 5, the 6th of 10). The checkpoint is that protocol run's own policy file
(<result folder>/runs/tracking/<algo>_s<seed>/, the run the result evaluated), evaluated again here, which must
give the result's recorded per-seed returns exactly; or, where the protocol's runs were not kept (its checkpoints
are ignored files), the seed retrained with exactly the protocol's config by lab/scripts/retrain_run.py
(`--retrained OUT`), whose returns the record sets beside the result's row with their difference (the protocols
train their seeds as one batched model, which a solo retrain equals only within float rounding that training
amplifies). The file is copied to cogol_ros/assets/ with tracking_selection.json: the rule, the ranking, the
card of each shipped seed (protocol, seed, rank, its source, training seconds) and the multi-seed paired
comparison.

    python lab/scripts/retrain_run.py tracking confirmatory cogol 3 --out lab/runs/retrain/tracking
    python lab/scripts/retrain_run.py tracking confirmatory situational 9 --out lab/runs/retrain/tracking
    python lab/scripts/ship_checkpoints.py --retrained lab/runs/retrain/tracking [--result RESULT]

Inventory (`--inventory`), the same rule on the COGOL runs by pooled test profit (the mean over the result's
`test_patterns`; default the headline, lab/results/inventory/6-confirmatory/inventory.json): the protocol's run
beside it (runs/inventory/cogol_s<seed>/) or the retrained one (`--retrained OUT`, the script's scores of it against
the result's row) is copied to cogol_ros/assets/inventory_cogol.safetensors, the protocol's tuned EWMA order-up-to
rule (in the result's rules folder, lab/results/inventory/rules/1-sku/ewma-order-up-to.json) to
cogol_ros/assets/inventory_ewma.json, and inventory_selection.json gets the rule, seed, rank, ranking, the card and
the summary's paired comparisons.

    python lab/scripts/retrain_run.py inventory 6-confirmatory cogol 4 --out lab/runs/retrain/inventory
    python lab/scripts/ship_checkpoints.py --inventory --retrained lab/runs/retrain/inventory

Lost sales (`--lost-sales`): the `hindsight` row of lab/results/lost-sales-learned/lyu16-learned/
lost-sales-learned.json has one training run (seed 0), so there is no choice to make: its policy.safetensors beside
the result (runs/hindsight/seed0/, the run the committed eval files scored: their run_config is checked against
its train.json) is copied to cogol_ros/assets/lost_sales_hindsight.safetensors. The demo's instance
(`cogol_bringup.demo.LOST_SALES_INSTANCE`) gets its CBS tuned with the true parameters (the committed
lab/results/lost-sales/lyu16/instances/<id>.json) as cogol_ros/assets/lost_sales_cbs.json, the online KM-CBS
rule of the lyu16 protocol (equal information) as lost_sales_online.json, and
lost_sales_selection.json the instance, its committed cold-start profits (the learner's, CBS's, the online
rule's, the published online method's) and where they come from.

    python lab/scripts/ship_checkpoints.py --lost-sales

`--lost-sales-rules` rewrites only the three shipped lost-sales rule files (lost_sales_cbs.json,
lost_sales_online.json, lost_sales_estimated.json) in the env's own spelling (env "lost_sales", no model kwarg),
through `load_rule` and `save_rule`, and refuses if a parameter, z or info would change.

    python lab/scripts/ship_checkpoints.py --lost-sales-rules
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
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
                  "result's test patterns; rank n // 2 + 1 of n, worst first)")


def _shown(path: Path) -> str:
    """A path as the selection record names it: relative to the checkout where it lies inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def select_inventory(result: dict, figures: Path, retrained: Path | None = None) -> tuple[dict, Path, Path]:
    """The selection record (`inventory_selection.json`), the chosen run's policy file and the EWMA rule file.
    Without `retrained` the protocol's own run (<figures>/runs/inventory/cogol_s<seed>/); with it (the OUT of
    `lab/scripts/retrain_run.py`) the seed trained again with the protocol's config, its profits per pattern (the
    script's scoring, as the protocol scores a run) set beside the result's row. SystemExit when the result is not
    a multi-seed protocol's (no summary, too few seeds, missing files)."""
    from cogol_ros.learn.policy import Policy
    from cogol_ros.envs.inventory import COVER_KWARGS
    from cogol_ros.inventory.rules import load_rule, make_rule
    from lab.reproduce.inventory import rules_folder

    summary = result.get("summary")
    if result.get("experiment") != "inventory" or not summary or "paired" not in summary:
        raise SystemExit("the inventory result has no summary (not the 5-seed protocol's inventory.json)")
    ranked = inventory_ranking(result)
    if len(ranked) < 3:
        raise SystemExit(f"the inventory result has {len(ranked)} cogol runs; the rule needs the protocol's seeds")
    pos = len(ranked) // 2
    seed, profit = ranked[pos]
    policy = (Path(retrained) if retrained is not None else figures) / "runs" / "inventory" / f"cogol_s{seed}" / \
        "policy.safetensors"
    rule = rules_folder(result, figures / "inventory.json") / "ewma-order-up-to.json"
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
        "rule": INVENTORY_RULE, "result": _shown(figures / "inventory.json"),
        "protocol": result["protocol"].get("version", ""), "test_patterns": result["test_patterns"],
        "env_kwargs": want, "seed": seed, "rank": f"{pos + 1} of {len(ranked)} (worst first)",
        "pooled_test_profit": profit, "ranking": [{"seed": s, "pooled_test_profit": v} for s, v in ranked],
        "seeds": summary["seeds"], "pooled_test_profit_by_method": pooled,
        "paired": {name: {k: v for k, v in pair.items() if k != "per_pattern"}
                   for name, pair in summary["paired"].items()},
        "aims": summary.get("aims", {}),
        "ewma_rule": {"file": _shown(rule), "params": ewma.meta["params"],
                      "info": ewma.meta["info"]},
    }
    if retrained is not None:
        report = json.loads((Path(retrained) / f"retrain_cogol_s{seed}.json").read_text())
        if Path(ROOT / report["policy"]).resolve() != policy.resolve() or report["protocol"] != selection["protocol"]:
            raise SystemExit(f"{retrained}/retrain_cogol_s{seed}.json scores {report['policy']} of protocol "
                             f"{report['protocol']!r}, not {policy}")
        wall = policy.parent / "wall.json"
        selection |= {"source": "retrained alone with the protocol's config (lab/scripts/retrain_run.py); the protocol "
                                "trained its seeds as one batched model",
                      "train_seconds": json.loads(wall.read_text())["train_seconds"] if wall.is_file() else None,
                      "reproduced": report["equal"], "profit_retrained": report["per_z_retrained"],
                      "profit_protocol": report["per_z_committed"],
                      "pooled_test_profit_retrained": report["pooled_test_retrained"],
                      "max_abs_difference": report["max_abs_difference"],
                      "ewma_rule_row_max_abs_difference": report.get("ewma_rule_row_max_abs_difference")}
    else:
        selection["source"] = "the protocol's own run"
    return selection, policy, ewma


def ship_inventory(result_path: Path, retrained: Path | None = None) -> int:
    from cogol_ros.inventory.rules import save_rule

    result = json.loads(result_path.read_text())
    selection, policy, rule = select_inventory(result, result_path.parent, retrained)
    assets = ROOT / "cogol_ros/assets"
    shutil.copyfile(policy, assets / "inventory_cogol.safetensors")
    save_rule(rule, assets / "inventory_ewma.json")
    (assets / "inventory_selection.json").write_text(json.dumps(selection, indent=1))
    print(f"cogol: seed {selection['seed']} (rank {selection['rank']}), pooled test profit "
          f"{selection['pooled_test_profit']:.2f}; wrote cogol_ros/assets/inventory_cogol.safetensors, "
          "inventory_ewma.json and inventory_selection.json")
    return 0


def ship_lost_sales() -> int:
    from cogol_bringup.demo import LOST_SALES_INSTANCE, LOST_SALES_PERIODS
    from cogol_ros.inventory.lost_sales_policy import LostSalesCBS, LostSalesOnlineCBS
    from lab.reproduce.lost_sales import LostSalesExperiment
    from cogol_ros.inventory.rules import save_rule

    figures = ROOT / "lab/results/lost-sales-learned/lyu16-learned"
    result = json.loads((figures / "lost-sales-learned.json").read_text())
    run = figures / "runs/hindsight/seed0"
    config = json.loads((run / "train.json").read_text()).get("config")
    scored = json.loads((figures / "eval/hindsight" / f"{LOST_SALES_INSTANCE}.json").read_text())
    if scored.get("run_config") != config:
        raise SystemExit(f"{run}: its train.json config is not the one the committed eval files scored")
    rules_file = ROOT / "lab/results/lost-sales/lyu16/instances" / f"{LOST_SALES_INSTANCE}.json"
    cbs = json.loads(rules_file.read_text())["result"]["tuned"]["capped_base_stock"]
    assets = ROOT / "cogol_ros/assets"
    shutil.copyfile(run / "policy.safetensors", assets / "lost_sales_hindsight.safetensors")
    save_rule(LostSalesCBS({"level": cbs["level"], "cap": cbs["cap"]}, {"observation": "censored"},
                           info={"instance": LOST_SALES_INSTANCE, "tuned": "with the true demand distribution "
                                 "(a reference with more information than the agent)", "source": _shown(rules_file)}),
              assets / "lost_sales_cbs.json")
    save_rule(LostSalesOnlineCBS(LostSalesExperiment().online, {"observation": "censored"},
                                 info={"config": "the lyu16 protocol's online rule (lab/results/lost-sales/lyu16)",
                                       "information": "what the agent sees: sales, stock-outs, L, p, h"}),
              assets / "lost_sales_online.json")
    cell = result["summary"]["instances"][LOST_SALES_INSTANCE]["profit"][str(LOST_SALES_PERIODS)]
    selection = {"instance": LOST_SALES_INSTANCE, "periods": LOST_SALES_PERIODS, "row": "hindsight", "seed": 0,
                 "seeds": 1, "source": _shown(run / "policy.safetensors"), "result": _shown(figures / "lost-sales-learned.json"),
                 "cold_start_profit": {k: cell[k] for k in ("hindsight", "hindsight_se", "cbs_true", "cbs_true_se",
                                                           "online_rule", "online_rule_se", "published_online")},
                 "trajectories": "the protocol's cold-start trajectories (common random numbers across the rows)"}
    (assets / "lost_sales_selection.json").write_text(json.dumps(selection, indent=1))
    print(f"wrote cogol_ros/assets/lost_sales_hindsight.safetensors (the hindsight row's only run), lost_sales_cbs.json "
          f"(CBS S={cbs['level']}, r={cbs['cap']} of {LOST_SALES_INSTANCE}), lost_sales_online.json (the online KM-CBS rule) "
          "and lost_sales_selection.json")
    return 0


LOST_SALES_RULES = ("lost_sales_cbs.json", "lost_sales_online.json", "lost_sales_estimated.json")


def respell_lost_sales_rules() -> int:
    """The shipped lost-sales rule files, read and written again by `load_rule` / `save_rule`: a file of the old
    spelling (env "inventory", env_kwargs model=lost_sales) comes out as env "lost_sales"; nothing else changes."""
    from cogol_ros.inventory.rules import load_rule, save_rule

    assets = ROOT / "cogol_ros/assets"
    for name in LOST_SALES_RULES:
        path = assets / name
        before = json.loads(path.read_text())
        rule = load_rule(path)
        after = json.loads(save_rule(rule, path).read_text())
        kept = {k: v for k, v in before["env_kwargs"].items() if not (k == "model" and v == "lost_sales")}
        same = {k: before.get(k) for k in ("format", "version", "rule", "params", "z", "info")}
        if ({k: after.get(k) for k in same} != same or after["env"] != "lost_sales" or after["env_kwargs"] != kept):
            path.write_text(json.dumps(before, indent=1))
            raise SystemExit(f"{path}: rewriting it would change more than its env spelling; left as it was")
        print(f"wrote {_shown(path)} (env {before['env']!r} -> 'lost_sales', env_kwargs {after['env_kwargs']})")
    return 0


def select_tracking(result: dict, figures: Path, retrained: Path | None = None) -> tuple[dict, dict[str, Path]]:
    """The selection record (`tracking_selection.json`) and, per shipped algo, the chosen run's policy file,
    evaluated here as the protocol evaluates its runs. Without `retrained`: the protocol's own run
    (<figures>/runs/tracking/<algo>_s<seed>/), which must give the result's recorded per-seed returns exactly.
    With `retrained` (the OUT of `lab/scripts/retrain_run.py`): that seed trained again with the protocol's config
    (OUT/runs/tracking/<algo>_s<seed>/), whose returns the record sets beside the result's row, with their
    difference. SystemExit when a file is missing or of another algo, or (the protocol's own run) its returns
    differ."""
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import evaluate_policy
    from cogol_ros.learn.policy import Policy
    from lab.reproduce.runs import z_key

    protocol, summary = result["protocol"], result.get("summary")
    if result.get("experiment") != "tracking" or not summary or "paired" not in summary:
        raise SystemExit("the tracking result has no summary (not a tracking protocol's tracking.json)")
    selection = {"rule": "median seed of the tracking protocol by pooled test return (rank n // 2 + 1 of n, "
                         "worst first)",
                 "result": _shown(figures / "tracking.json"), "protocol": protocol.get("version", ""),
                 "z_test": result["test_z"], "algos": {},
                 "paired": {k: v for k, v in summary["paired"]["cogol-situational"].items() if k in result["test_z"]},
                 "paired_pooled_test": summary["paired_pooled"]["cogol-situational"]["test"],
                 "seeds": summary["seeds"]}
    policies, spec = {}, get_spec("tracking")
    runs = (Path(retrained) if retrained is not None else figures) / "runs" / "tracking"
    for algo in ALGOS:
        ranked = ranking(result, algo)
        if len(ranked) < 3:
            raise SystemExit(f"the tracking result has {len(ranked)} {algo} runs; the rule needs the protocol's seeds")
        pos = len(ranked) // 2
        seed = ranked[pos][0]
        path = runs / f"{algo}_s{seed}" / "policy.safetensors"
        if not path.is_file():
            raise SystemExit(f"{path} is missing (" + (f"lab/scripts/retrain_run.py tracking {selection['protocol']} "
                             f"{algo} {seed} --out {retrained} trains it" if retrained is not None else
                             "run the result's command first: it trains what is missing") + ")")
        policy, per_z = Policy.load(path), {}
        if policy.algo != algo:
            raise SystemExit(f"{path}: a {policy.algo!r} policy, not {algo!r}")
        for name in protocol["eval_sets"]:
            res = evaluate_policy(policy, "tracking", spec.z_set(name), episodes=protocol["eval_episodes"],
                                  seed=protocol["eval_seed"])
            per_z.update({z_key(r["z"]): r["mean"] for r in res["per_z"]})
        want = next(r["per_z"] for r in result["runs"] if r["algo"] == algo and r["seed"] == seed)
        if per_z != want and retrained is None:
            raise SystemExit(f"{algo} seed {seed}: {path} returns {per_z}, not the protocol's {want}")
        policies[algo] = path
        card = {"seed": seed, "rank": f"{pos + 1} of {len(ranked)} (worst first)",
                "pooled_test_return": dict(ranked)[seed],
                "ranking": [{"seed": s, "pooled_test_return": v} for s, v in ranked], "per_z": per_z}
        if retrained is not None:
            wall = path.parent / "wall.json"
            pooled = float(np.mean([per_z[z] for z in result["test_z"]]))
            card |= {"source": "retrained alone with the protocol's config (lab/scripts/retrain_run.py); the protocol "
                               "trained its seeds as one batched model",
                     "train_seconds": json.loads(wall.read_text())["train_seconds"] if wall.is_file() else None,
                     "reproduced": per_z == want, "per_z_protocol": want,
                     "pooled_test_return_retrained": pooled,
                     "max_abs_difference": max(abs(per_z[z] - want[z]) for z in want)}
        else:
            card["source"] = "the protocol's own run"
        selection["algos"][algo] = card
    return selection, policies


HEADLINES = {"tracking_selection.json": "lab/results/tracking/confirmatory/tracking.json",
             "inventory_selection.json": "lab/results/inventory/6-confirmatory/inventory.json"}
"""The headline result whose listed claims each shipped selection record carries for the demo to quote."""


def headline_block(result_path: Path) -> dict:
    """What the demo quotes of a headline protocol: its name, file and every listed claim as the result has it."""
    result = json.loads(result_path.read_text())
    conf = result["summary"]["confirmatory"]
    return {"protocol": conf["protocol"], "result": _shown(result_path), "seeds": len(result["protocol"]["seeds"]),
            "claims": [{k: c[k] for k in ("name", "comparison", "where", "mean", "ci95", "p_holm", "holds")}
                       for c in conf["claims"]]}


def write_headlines() -> int:
    """Put each headline protocol's claims into the shipped selection records (the checkpoints stay as shipped)."""
    for name, result in HEADLINES.items():
        path = ROOT / "cogol_ros/assets" / name
        selection = json.loads(path.read_text())
        selection["headline"] = headline_block(ROOT / result)
        path.write_text(json.dumps(selection, indent=1) + "\n")
        print(f"wrote the headline of {result} into {path.relative_to(ROOT)}")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--headlines", action="store_true",
                   help="only put each headline protocol's listed claims into the shipped selection records")
    p.add_argument("--result", default=None,
                   help="the protocol's result (default its HEADLINE: lab/results/tracking/confirmatory/tracking.json, "
                        "or lab/results/inventory/6-confirmatory/inventory.json with --inventory)")
    p.add_argument("--retrained", default=None,
                   help="ship the chosen seeds retrained by lab/scripts/retrain_run.py into this OUT folder (the "
                        "protocol's runs were not kept), their returns set beside the result's rows")
    p.add_argument("--inventory", action="store_true",
                   help="ship the inventory COGOL checkpoint and EWMA rule by the inventory rule")
    p.add_argument("--lost-sales", action="store_true",
                   help="ship the lost-sales hindsight policy, the demo instance's CBS and their committed figures")
    p.add_argument("--lost-sales-rules", action="store_true",
                   help="only rewrite the shipped lost-sales rule files in the env's own spelling (env lost_sales)")
    a = p.parse_args()
    if a.lost_sales_rules:
        return respell_lost_sales_rules()
    if a.headlines:
        return write_headlines()
    if a.lost_sales:
        return ship_lost_sales()
    if a.inventory:
        code = ship_inventory(Path(a.result or ROOT / HEADLINES["inventory_selection.json"]),
                              None if a.retrained is None else Path(a.retrained))
        return code or write_headlines()
    result_path = Path(a.result or ROOT / HEADLINES["tracking_selection.json"])
    selection, policies = select_tracking(json.loads(result_path.read_text()), result_path.parent,
                                          None if a.retrained is None else Path(a.retrained))
    for algo, path in policies.items():
        shutil.copyfile(path, ROOT / f"cogol_ros/assets/tracking_{algo}.safetensors")
        sel = selection["algos"][algo]
        same = ("its returns equal the protocol's" if sel.get("reproduced", True) else
                f"its returns differ from the protocol's row by at most {sel['max_abs_difference']:.3g}")
        print(f"{algo}: seed {sel['seed']} (rank {sel['rank']}), {same}")
    (ROOT / "cogol_ros/assets/tracking_selection.json").write_text(json.dumps(selection, indent=1))
    print("wrote cogol_ros/assets/tracking_{cogol,situational}.safetensors and tracking_selection.json")
    return write_headlines()


if __name__ == "__main__":
    raise SystemExit(main())
