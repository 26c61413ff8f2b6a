"""Confirmatory (issue 31, item 5a): the hindsight learner on the seasonal warehouse's plant
(`cogol_ros.inventory.seasonal_hindsight`) against the EWMA order-up-to rule and the told-z rule, pooled over the test
patterns and the CSV warehouse, by the protocol in
`lab/results/inventory/seasonal-hindsight-confirmatory/protocol.json` (learner, seeds, evaluation seed, claims and
test, committed before this script's first run).

    python lab/scripts/seasonal_confirmatory.py      # ~30 min here (5 training runs); writes result.json beside it

The rules are the files protocol "6-confirmatory" tuned (`lab/results/inventory/rules/1-sku`: the EWMA rule on the
training patterns, the told-z rule per test pattern), the CSV warehouse its held-out half (regenerated from its seed).
Every method plays the same episodes (the env's demand and initial stock of the evaluation seed). Training runs go
to `lab/runs/seasonal-hindsight/` (git-ignored) and resume; a finished one is not trained again. The script refuses a
protocol that is not committed as it is; `--out` (tests: a tiny protocol) writes elsewhere and skips that check.
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cogol_ros.envs import get_spec
from cogol_ros.inventory import rules
from cogol_ros.inventory.seasonal_hindsight import SeasonalHindsightConfig, SeasonalHindsightPolicy, train
from lab.protocols import claim_tests, open_protocol, print_claims
from lab.reproduce.inventory import HISTORY, InventoryExperiment, evaluate_all, rule_env_kwargs, split_history, \
    write_history
from lab.reproduce.runs import z_key

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "lab/results/inventory/seasonal-hindsight-confirmatory/protocol.json"


def evaluation_set(protocol: dict) -> tuple[InventoryExperiment, dict[str, np.ndarray], np.ndarray]:
    """(the experiment whose env and history are reused, with the protocol's evaluation seed and episodes; the test
    patterns by key; the held-out history sequences)."""
    exp = InventoryExperiment(version=protocol["rules_protocol"])
    exp.eval_seed, exp.eval_episodes = int(protocol["eval_seed"]), int(protocol["eval_episodes"])
    with tempfile.TemporaryDirectory() as tmp:
        _, held_out = split_history(write_history(Path(tmp), exp), exp)
    test = {z_key(z): z for z in get_spec("inventory").z_set("test")}
    keep = protocol.get("patterns")
    if keep is not None:
        test = {k: z for k, z in test.items() if k in keep}
        held_out = held_out if HISTORY in keep else None
    return exp, test, held_out


def rule_rows(protocol: dict, exp, test, held_out) -> dict[str, dict[str, float]]:
    """Profit per pattern of each deployable rule (one file each) and the told-z rule (a file per pattern)."""
    folder = ROOT / protocol["rules_dir"]
    kw = rule_env_kwargs(exp)
    out: dict[str, dict[str, float]] = {}
    for name, file in protocol["references"].items():
        if name == "told_z":
            continue
        rule = rules.load_rule(folder / file)
        out[name] = {k: v["profit"] for k, v in evaluate_all(rule.with_streams, test, held_out, exp, kw).items()}
    out["told_z"] = {}
    for key in [*test, *([HISTORY] if held_out is not None else [])]:
        rule = rules.load_rule(folder / protocol["references"]["told_z"].format(key=key.replace(",", "_")))
        rows = evaluate_all(rule.with_streams, {key: test[key]} if key in test else {},
                            held_out if key == HISTORY else None, exp, kw)
        out["told_z"][key] = rows[key]["profit"]
    return out


def learner_rows(protocol: dict, arm: str, exp, test, held_out, runs: Path) -> list[dict]:
    """Per training seed of `arm`: its profit per pattern and its training seconds (a finished run is reused)."""
    out = []
    for seed in protocol["seeds"]:
        cfg = SeasonalHindsightConfig(**{**protocol["arms"][arm], "seed": int(seed)})
        t0 = time.perf_counter()
        path = train(cfg, runs / f"{arm}-s{seed}", progress=False)
        seconds = time.perf_counter() - t0
        policy = SeasonalHindsightPolicy.load(path)
        rows = evaluate_all(policy.with_streams, test, held_out, exp, {"action": "order_quantity"})
        out.append({"seed": int(seed), "seconds_now": seconds, "profit": {k: v["profit"] for k, v in rows.items()},
                    "fill_rate": {k: v["fill_rate"] for k, v in rows.items()}})
        print(f"{arm} seed {seed}: pooled {np.mean(list(out[-1]['profit'].values())):.2f} ({seconds:.0f} s)", flush=True)
    return out


def main(argv=None) -> int:
    path, protocol, out = open_protocol(__doc__.splitlines()[0], PROTOCOL, argv)
    exp, test, held_out = evaluation_set(protocol)
    keys = [*test, *([HISTORY] if held_out is not None else [])]
    refs = rule_rows(protocol, exp, test, held_out)
    committed = path.resolve().parent.parent == PROTOCOL.resolve().parent.parent  # lab/results/inventory/<protocol>
    runs = ROOT / "lab/runs/seasonal-hindsight" / protocol.get("runs_of", protocol["protocol"]) if committed \
        else out.parent / "runs"
    arms = {arm: learner_rows(protocol, arm, exp, test, held_out, runs) for arm in protocol["arms"]}
    pooled = {arm: [float(np.mean([r["profit"][k] for k in keys])) for r in rows] for arm, rows in arms.items()}
    pooled.update({name: float(np.mean([rows[k] for k in keys])) for name, rows in refs.items()})
    pairs = []
    for claim in protocol["claims"]:
        a, b = pooled[claim["arm"]], pooled[claim["reference"]]
        b = [x * float(claim.get("factor", 1.0)) for x in (b if isinstance(b, list) else [b] * len(a))]
        pairs.append((claim, a, b))  # paired per training seed (a rule's reference is the same for every seed)
    tested = claim_tests(pairs)
    result = {"protocol": protocol["protocol"], "patterns": keys, "references": refs, "pooled": pooled,
              "share_of_told_z": {arm: float(np.mean(pooled[arm])) / pooled["told_z"] for arm in arms},
              "arms": arms, "claims": tested}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    for name, v in pooled.items():
        print(f"pooled over {len(keys)} rows, {name}: {np.mean(v):.2f}"
              + (f" (seeds {', '.join(f'{p:.1f}' for p in v)})" if isinstance(v, list) else ""))
    print_claims(tested, "profit per episode", "seeds", 2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
