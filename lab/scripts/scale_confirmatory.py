"""Confirmatory: the shipped scale-free lost-sales files at every problem of a scale sweep, against CBS tuned with the
true demand (T = 2000) and the online KM rule (T = 200), by the protocol in
`lab/results/lost-sales-scale/scale-confirmatory/protocol.json` (problems, seed, claims and test, committed before
this script and its first run).

    python lab/scripts/scale_confirmatory.py      # about 40 min here (2 cores); resumable, problem by problem

Every policy starts cold on the same demand of each problem (common random numbers). CBS-true is tuned on a separate
sample of the problem's demand model; the online KM rule runs where its simulator holds the pipeline (L <= 10).
Finished problems go to `<result>.partial.json` as they end, so an interrupted run goes on where it stopped. The
result holds the claims and the shares of CBS-true; the per-trajectory profits they come from go beside it as
`<result>.profits.json.gz` (`read_profits`). The
script refuses a protocol file that is not committed as it is; `--out` (tests: a tiny protocol) writes elsewhere and
skips that check.
"""
from __future__ import annotations

import gzip
import json
import time
from pathlib import Path

import numpy as np

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.inventory.agent_files import load_agent_file
from cogol_ros.inventory.history_replay import Economics, replay
from cogol_ros.inventory.lost_sales_rules import simulate_cbs, tune_cbs_at_scale
from cogol_ros.inventory.online_cbs import run_online_cbs
from lab.protocols import claim_tests, open_protocol, print_claims

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "lab/results/lost-sales-scale/scale-confirmatory/protocol.json"
KM_MAX_LEAD = 10
"""The online KM rule's simulator holds a pipeline of at most 10 periods."""


def problems(protocol: dict) -> list[dict]:
    """The protocol's problems in its order (family, then mean, then lead time), each with its index."""
    p = protocol["problems"]
    out = []
    for family, size in p["families"].items():
        for mean in p["means"]:
            for lead in p["lead_times"]:
                out.append({"key": f"{family}-m{mean:g}-L{lead}", "family": family, "dispersion": size,
                            "mean": float(mean), "lead_time": int(lead), "index": len(out)})
    return out


def run_problem(prob: dict, protocol: dict) -> dict:
    """Per trajectory, each policy's mean profit per period over the first T periods, T in the protocol's horizons."""
    n, periods, seed = protocol["trajectories"], protocol["periods"], protocol["seed"]
    horizons = sorted(int(t) for t in protocol["horizons"])
    p, h, lead = protocol["economics"]["penalty"], protocol["economics"]["holding_cost"], prob["lead_time"]
    model = DemandModel.stationary(prob["family"], prob["mean"], prob["dispersion"])
    demand = model.sample((n, periods), np.random.default_rng([seed, 0, prob["index"]]))
    tune = model.sample((32, max(periods, 1000)), np.random.default_rng([seed, 1, prob["index"]]))
    s, r, _ = tune_cbs_at_scale(tune, lead, h, p, 100)
    by_t = {"cbs-true": {t: v[0] for t, v in simulate_cbs(demand, lead, h, p, [s], [r], 0, horizons).profit_prefix.items()}}
    if lead <= KM_MAX_LEAD:
        by_t["online-km-cbs"] = run_online_cbs(demand, lead, h, p, horizons).profit_prefix
    econ = Economics(lead_time=lead, holding_cost=h, penalty=p, warmup=0)
    for agent, path in protocol["agents"].items():
        cum = np.cumsum(replay(load_agent_file(ROOT / path), demand, econ)["profit"], axis=1)
        by_t[agent] = {t: cum[:, t - 1] / t for t in horizons}
    return {"cbs_true": {"level": int(s), "cap": int(r)},
            "profit_per_period": {name: {str(t): np.round(v[t], 6).tolist() for t in horizons}
                                  for name, v in by_t.items()}}


def claims_of(protocol: dict, results: dict) -> list[tuple[dict, list[float], list[float]]]:
    """(claim, a values, b values) of every listed claim, in the protocol's order: per kind, agent, then problem."""
    last, first = str(max(protocol["horizons"])), str(min(protocol["horizons"]))
    pairs = []
    for kind in protocol["claims"]:
        km = "KM" in kind["kind"]
        for agent in kind["agents"]:
            for prob in problems(protocol):
                prof = results[prob["key"]]["profit_per_period"]
                if km and "online-km-cbs" not in prof:
                    continue
                claim = {"name": f"{agent} {kind['kind']}, {prob['key']}", "agent": agent, "problem": prob["key"],
                         "kind": kind["kind"]}
                if km:
                    pairs.append((claim, prof[agent][first], prof["online-km-cbs"][first]))
                else:
                    pairs.append((claim, prof[agent][last], [0.99 * x for x in prof["cbs-true"][last]]))
    return pairs


def relative(results: dict, horizon: str) -> dict[str, dict[str, float]]:
    """problem -> policy -> its mean profit over CBS-true's at `horizon`."""
    return {key: {name: float(np.mean(v[horizon]) / np.mean(r["profit_per_period"]["cbs-true"][horizon]))
                  for name, v in r["profit_per_period"].items()} for key, r in results.items()}


def profits_path(out: Path) -> Path:
    """Where the per-trajectory profits of result `out` go: beside it, gzip-compressed (the tracked results have a
    budget; the claims and tables need only the summary)."""
    return out.with_name(out.stem + ".profits.json.gz")


def write_profits(path: Path, results: dict) -> None:
    with gzip.open(path, "wt") as f:
        f.write(json.dumps(results, separators=(",", ":")))


def read_profits(path: str | Path) -> dict:
    """problem -> {"cbs_true", "profit_per_period": policy -> horizon -> per-trajectory profits}."""
    with gzip.open(path, "rt") as f:
        return json.loads(f.read())


def main(argv=None) -> int:
    path, protocol, out = open_protocol(__doc__.splitlines()[0], PROTOCOL, argv)
    partial = out.with_name(out.stem + ".partial.json")
    results = json.loads(partial.read_text()) if partial.exists() else {}
    t0 = time.time()
    for prob in problems(protocol):
        if prob["key"] not in results:
            results[prob["key"]] = run_problem(prob, protocol)
            partial.write_text(json.dumps(results, separators=(",", ":")))
        rel = relative({prob["key"]: results[prob["key"]]}, str(max(protocol["horizons"])))[prob["key"]]
        print(f"{prob['key']}: " + ", ".join(f"{k} {v:.3f}" for k, v in rel.items()) + f" ({time.time() - t0:.0f} s)",
              flush=True)
    claims = claim_tests(claims_of(protocol, results))
    for c in claims:
        del c["diffs"]  # the per-trajectory profits are stored; the differences follow from them
    result = {"protocol": protocol["protocol"], "claims": claims,
              "relative_to_cbs_true": {t: relative(results, t) for t in map(str, protocol["horizons"])},
              "holding": sum(c["holds"] for c in claims), "of": len(claims),
              "cbs_true": {key: r["cbs_true"] for key, r in results.items()}, "profits": profits_path(out).name}
    write_profits(profits_path(out), results)
    out.write_text(json.dumps(result, separators=(",", ":")))
    partial.unlink()
    print_claims(claims, "profit per period, difference", "trajectories")
    print(f"{result['holding']} of {result['of']} claims hold; wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
