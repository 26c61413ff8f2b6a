"""Confirmatory: the shipped scale-free lost-sales files after a level shift and under a trend, against CBS re-tuned
by an oracle told the change, by the protocol in `lab/results/lost-sales-scale/change-confirmatory/protocol.json`
(scenarios, seed, claims and test, committed before this script's first run).

    python lab/scripts/change_confirmatory.py      # a few minutes here; writes result.json beside the protocol

Every policy starts cold on the same Poisson demand (common random numbers) and is scored over the whole path. The
oracle knows the mean path: CBS-true of each block's mean (the shift: before and after it; the trend: every 100
periods). The script refuses a protocol file that is not committed as it is; `--out` (tests: a tiny protocol)
writes elsewhere and skips that check.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cogol_ros.envs.demand_families import DemandModel
from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.inventory.agent_files import load_agent_file
from cogol_ros.inventory.history_replay import Economics, replay
from cogol_ros.inventory.lost_sales_rules import tune_cbs_at_scale
from lab.protocols import claim_tests, open_protocol, print_claims

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "lab/results/lost-sales-scale/change-confirmatory/protocol.json"
TREND_BLOCK = 100


def mean_path(spec: dict, periods: int) -> np.ndarray:
    """The demand's mean per period (T,)."""
    t = np.arange(periods)
    if spec["kind"] == "shift":
        return np.where(t < spec["at"], spec["before"], spec["after"]).astype(np.float64)
    if spec["kind"] == "trend":
        return spec["start"] + (spec["end"] - spec["start"]) * t / max(periods - 1, 1)
    raise ValueError(f"mean path kind must be shift or trend, got {spec['kind']!r}")


def oracle_blocks(spec: dict, periods: int) -> list[tuple[int, int, float]]:
    """(first period, end, mean) of the blocks the oracle tunes CBS-true for."""
    if spec["kind"] == "shift":
        return [(0, spec["at"], spec["before"]), (spec["at"], periods, spec["after"])]
    mean = mean_path(spec, periods)
    return [(a, min(a + TREND_BLOCK, periods), float(mean[(a + min(a + TREND_BLOCK, periods) - 1) // 2]))
            for a in range(0, periods, TREND_BLOCK)]


def oracle_profit(demand: np.ndarray, spec: dict, econ: dict, seed: int) -> tuple[np.ndarray, list[dict]]:
    """Per trajectory, mean profit per period of CBS-true re-tuned at each block, and the tuned (S, r) per block."""
    n, periods = demand.shape
    lead, h, p = econ["lead_time"], econ["holding_cost"], econ["penalty"]
    tuned = []
    for k, (a, b, m) in enumerate(oracle_blocks(spec, periods)):
        tune = DemandModel.stationary("poisson", m).sample((32, 1000), np.random.default_rng([seed, 1, k]))
        s, r, _ = tune_cbs_at_scale(tune, lead, h, p, 100)
        tuned.append({"from": a, "to": b, "mean": m, "level": int(s), "cap": int(r)})
    batch = LostSalesBatch(n, lead, p, h, max_lead_time=max(lead, 1))
    profit = np.zeros(n)
    for blk in tuned:
        for t in range(blk["from"], blk["to"]):
            profit += batch.step(capped_base_stock(blk["level"], batch.position, blk["cap"]), demand[:, t]).profit
    return profit / periods, tuned


def run_scenario(name: str, spec: dict, protocol: dict) -> dict:
    periods, n, seed = protocol["periods"], protocol["trajectories"], protocol["seed"]
    e = protocol["economics"]
    index = list(protocol["scenarios"]).index(name)
    demand = np.random.default_rng([seed, 0, index]).poisson(mean_path(spec["mean_path"], periods)[None, :] * np.ones((n, 1)))
    oracle, tuned = oracle_profit(demand, spec["mean_path"], e, seed + index)
    econ = Economics(lead_time=e["lead_time"], holding_cost=e["holding_cost"], penalty=e["penalty"], warmup=0)
    profit = {"oracle": oracle.tolist()}
    for agent, path in protocol["agents"].items():
        profit[agent] = replay(load_agent_file(ROOT / path), demand, econ)["profit"].mean(-1).tolist()
    return {"oracle_tuning": tuned, "profit_per_period": profit,
            "relative_to_oracle": {a: float(np.mean(v) / np.mean(oracle)) for a, v in profit.items() if a != "oracle"}}


def main(argv=None) -> int:
    path, protocol, out = open_protocol(__doc__.splitlines()[0], PROTOCOL, argv)
    scenarios = {name: run_scenario(name, spec, protocol) for name, spec in protocol["scenarios"].items()}
    pairs = []
    for c in protocol["claims"]:
        prof = scenarios[c["scenario"]]["profit_per_period"]
        pairs.append((dict(c), prof[c["agent"]], [0.98 * x for x in prof["oracle"]]))
    result = {"protocol": protocol["protocol"], "scenarios": scenarios, "claims": claim_tests(pairs)}
    out.write_text(json.dumps(result, separators=(",", ":")))
    for name, s in scenarios.items():
        print(f"{name}: " + ", ".join(f"{k} {v:.3f} of the oracle" for k, v in s["relative_to_oracle"].items()))
    print_claims(result["claims"], "profit - 0.98 x the oracle's, per period,", "trajectories")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
