"""Confirmatory: off-dynamics adaptation of the shipped scale-free learned model on each target warehouse's own
history, by the protocol in `lab/results/lost-sales-scale/adapt-confirmatory/protocol.json` (claims, targets,
metric and test, committed before this script's first run).

    python lab/scripts/adapt_confirmatory.py      # ~10 min here; writes result.json beside the protocol

Each target warehouse (a generated company's warehouses, and the shipped warehouse export) is one history file.
`cogol adapt` fine-tunes the shipped model on its first year (through the known lost-sales plant, no interaction);
`cogol backtest` then replays the whole history for the shipped model, the adapted one and the scale-free rule,
scoring the second year only. The claims are tested over the series, Holm over the claims. The script refuses to
run a protocol file that is not committed as it is (a claim changed after the fact would not be confirmatory).
`--out` (tests: a tiny protocol) writes elsewhere and skips that check.
"""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from cogol_ros.cli import main as cogol
from cogol_ros.data.company import generate_company
from lab.protocols import claim_tests, open_protocol, print_claims

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "lab/results/lost-sales-scale/adapt-confirmatory/protocol.json"


def warehouse_files(protocol: dict, folder: Path) -> dict[str, Path]:
    """One history CSV (date, sku, quantity) per target warehouse."""
    files = {}
    g = protocol["targets"].get("generated")
    if g:
        co = generate_company(g["warehouses"], g["skus"], g["days"], seed=g["seed"], start=g["start"],
                              joins=g["joins"], leaves=g["leaves"])
        dates = [d.isoformat() for d in co.dates]
        for w in co.warehouses:
            cols = [j for j, (wh, _) in enumerate(co.series) if wh == w]
            path = folder / f"{w}.csv"
            with path.open("w") as f:
                f.write("date,sku,quantity\n")
                for t, day in enumerate(dates):
                    for j in cols:
                        if co.active[t, j]:
                            f.write(f"{day},{co.series[j][1]},{int(co.quantity[t, j])}\n")
            files[w] = path
    c = protocol["targets"].get("csv")
    if c:
        files["csv"] = ROOT / c["file"]
    return files


def run_target(name: str, history: Path, protocol: dict, folder: Path) -> dict[str, dict[str, dict[str, float]]]:
    """Per policy (shipped, adapted, rule), per SKU: the backtest's profit per day and demand of the scored year."""
    e = protocol["economics"]
    econ = ["--lead-time", str(e["lead_time"]), "--holding-cost", str(e["holding_cost"]), "--penalty", str(e["penalty"])]
    model = str(ROOT / protocol["model"])
    adapted = folder / f"{name}-adapted.safetensors"
    if cogol(["adapt", str(history), model, "--until", "2024-12-31", "--episodes", str(protocol.get("episodes", 30)),
              "--seed", "0", "--out", str(adapted)] + econ) != 0:
        raise RuntimeError(f"cogol adapt failed on {history}")
    out = folder / f"{name}-backtest.json"
    if cogol(["backtest", str(history), model, str(adapted), str(ROOT / protocol["rule"]), "--warmup", "366",
              "--json", str(out)] + econ) != 0:
        raise RuntimeError(f"cogol backtest failed on {history}")
    doc = json.loads(out.read_text())
    names = list(doc["policies"])  # in the order given: shipped, adapted, rule
    return {role: doc["policies"][n]["per_sku"] for role, n in zip(("shipped", "adapted", "rule"), names)}


def evaluate(per_target: dict[str, dict], protocol: dict) -> dict:
    """The metric per series and each claim's test, Holm over the claims."""
    p = protocol["economics"]["penalty"]
    keys, left_out, values = [], [], {"shipped": [], "adapted": [], "rule": []}
    for target, roles in per_target.items():
        for sku, row in roles["shipped"].items():
            scored_days = 365
            mean_demand = row["demand"] / scored_days
            if mean_demand <= 0:
                left_out.append(f"{target}/{sku}")
                continue
            keys.append(f"{target}/{sku}")
            for role in values:
                values[role].append(roles[role][sku]["profit_per_period"] / (p * mean_demand))
    claims = claim_tests([(dict(c), values[c["a"]], values[c["b"]]) for c in protocol["claims"]])
    return {"series": keys, "left_out_no_demand": left_out, "share_of_max_profit": values, "claims": claims}


def main(argv=None) -> int:
    path, protocol, out = open_protocol(__doc__.splitlines()[0], PROTOCOL, argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        per_target = {name: run_target(name, hist, protocol, folder)
                      for name, hist in warehouse_files(protocol, folder).items()}
    result = {"protocol": protocol["protocol"], "protocol_file": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
              "per_target": per_target, **evaluate(per_target, protocol)}
    out.write_text(json.dumps(result, separators=(",", ":")))
    print_claims(result["claims"], "mean difference as a share of the most a series could earn", "series", 4)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
