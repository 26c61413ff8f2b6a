"""Per-module counts of `mutmut results --all true` output (lines "    module.x_func__mutmut_N: status").

Usage: python scripts/mutation_summary.py results.txt
Score = killed / (killed + survived + no tests + timeout-free others); "timeout" counts as killed
(the mutant made the tests run past mutmut's limit, which a test run notices).
"""
from __future__ import annotations

import collections
import sys


def main(path: str) -> None:
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for line in open(path, encoding="utf-8"):
        name, sep, status = line.strip().rpartition(": ")
        if not sep or "__mutmut_" not in name:
            continue
        module = name.split(".x" if ".x" in name else ".", 1)[0]
        counts[module][status] += 1
    total: collections.Counter = collections.Counter()
    print(f"{'module':28} {'mutants':>7} {'killed':>6} {'timeout':>7} {'survived':>8} {'no tests':>8} {'other':>5} {'score':>6}")
    for module in sorted(counts) + ["total"]:
        c = total if module == "total" else counts[module]
        if module != "total":
            total.update(c)
        n = sum(c.values())
        killed = c["killed"] + c["timeout"]
        other = n - killed - c["survived"] - c["no tests"]
        print(f"{module:28} {n:7d} {c['killed']:6d} {c['timeout']:7d} {c['survived']:8d} {c['no tests']:8d} "
              f"{other:5d} {killed / max(n, 1):6.1%}")


if __name__ == "__main__":
    main(sys.argv[1])
