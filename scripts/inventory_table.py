"""Print the markdown tables of docs/results.md section 4 from an inventory result (`cogol reproduce inventory`).

    python scripts/inventory_table.py docs/figures/inventory.json

Cells: mean profit per 100-day episode [95% interval] / fill rate, per pattern and method; then the test-pooled
profit, the per-seed paired differences of the summary and the aims."""
from __future__ import annotations

import argparse
import json

METHODS = ("base-stock-tuned", "capped-base-stock", "ewma-order-up-to", "seasonal-order-up-to",
           "best-constant-level", "forecast-told-z", "situational", "cogol-no-offdyn", "cogol")
AGENTS = ("situational", "cogol-no-offdyn", "cogol")


def cell(row: dict | None, agent: bool) -> str:
    if row is None:
        return "-"
    ci = f" [{row['profit_ci95'][0]:.0f}, {row['profit_ci95'][1]:.0f}]" if agent else ""
    return f"{row['profit']:.0f}{ci} / {row['fill_rate']:.2f}"


def tables(result: dict) -> str:
    table, train, test = result["table"], result["train_patterns"], result["test_patterns"]
    methods = [m for m in METHODS if m in table]
    lines = ["| pattern | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for key in train + test:
        name = "CSV warehouse" if key == "history" else key
        tag = "train" if key in train else "test"
        lines.append(f"| {name} ({tag}) | " + " | ".join(cell(table[m].get(key), m in AGENTS) for m in methods) + " |")
    pooled = result["summary"]["pooled_test_profit"]
    best = max(pooled.values())
    lines.append("| **test pooled profit** | " + " | ".join(
        f"**{pooled[m]:.0f}**" if pooled[m] == best else f"{pooled[m]:.0f}" for m in methods) + " |")
    lines += ["", "| comparison | per-seed differences | mean | t 95% | bootstrap 95% | holds? |",
              "|---|---|---|---|---|---|"]
    for name, p in result["summary"]["paired"].items():
        diffs = ", ".join(f"{d:+.1f}" for d in p["diffs"])
        lines.append(f"| {name.replace('-', ' - ', 1)} | {diffs} | {p['mean']:+.1f} | [{p['ci95'][0]:+.1f}, "
                     f"{p['ci95'][1]:+.1f}] | [{p['ci95_bootstrap'][0]:+.1f}, {p['ci95_bootstrap'][1]:+.1f}] | "
                     f"{p['holds']} |")
    lines += ["", "aims: " + json.dumps(result["summary"].get("aims"))]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result")
    a = ap.parse_args()
    with open(a.result) as f:
        print(tables(json.load(f)))


if __name__ == "__main__":
    main()
