"""What COGOL's relabelled tuples get wrong on lost sales (`lab.checks.lost_sales_relabel`, whose docstring
defines each measure): a trained lyu16-learned SAC run's own VAE and offline test beliefs, relabelling the tuples its
policy collects on the training distribution, against what the test demand process would have made of the same
period (no instance, no return read).

    PYTHONPATH=. .venv/bin/python lab/scripts/lost_sales_relabel_check.py \
        --run lab/results/lost-sales-learned/lyu16-learned/runs/cogol/seed0 \
        --out lab/results/lost-sales-learned/relabel-check/relabel_check.json

(the run: `python -m lab.reproduce.lost_sales_learned --rows cogol`, about 15 min here.)
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lab.checks.lost_sales_relabel import check


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True, type=Path, help="a trained run folder with its resume file")
    ap.add_argument("--episodes", type=int, default=1, help="rounds of the run's training envs")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    result = {"run": str(a.run), "episodes": a.episodes, "seed": a.seed, **check(a.run, a.episodes, a.seed)}
    result["wall_seconds"] = time.perf_counter() - t0
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, separators=(",", ":")))
    for name, s in {"pooled": result["pooled"], **result.get("per_test_process", {})}.items():
        print(f"{name:>24}: infeasible {100 * s['infeasible_share']:.1f}%, flag contradicts "
              f"{100 * s['flag_contradicts_share']:.1f}%, |c~ - real sales| {s['left_mismatch_mean']:.2f}; imagined "
              f"sales {s['imagined_sales_mean']:.2f} vs test {s['test_sales_mean']:.2f} (real {s['real_sales_mean']:.2f}),"
              f" |c~ - test| {s['imagined_minus_test_sales_mae']:.2f} (floor {s['test_redraw_sales_mae']:.2f}), stock-outs "
              f"{100 * s['imagined_stockout_share']:.0f}% vs test {100 * s['test_stockout_share']:.0f}%")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
