"""Where a cheetah protocol's trained policies take the cheetah, on the training and on the test patterns
(`lab.reproduce.cheetah.coverage_check`): the share of steps more than 0.5 m ahead of the start or behind
it, and the extremes of x, one episode per pattern and seed at the protocol's evaluation seed. It needs the runs'
checkpoints (`lab/results/cheetah/<protocol>/runs/`, not committed: on a fresh machine, run the protocol first).

    python lab/scripts/cheetah_coverage.py lab/results/cheetah/confirmatory/cheetah.json --algo cogol
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv: list[str] | None = None) -> dict:
    from lab.reproduce.cheetah import coverage_check
    from lab.reproduce.runs import run_dir, runs_folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", help="a cheetah.json that `cogol reproduce cheetah` wrote")
    ap.add_argument("--algo", default="cogol")
    ap.add_argument("--ahead", type=float, default=0.5, help="metres from the start that count as ahead / behind")
    args = ap.parse_args(argv)
    result = json.load(open(args.result))
    runs = runs_folder(Path(args.result).parent, result["protocol"]["env"])  # the result's own runs
    seeds = [r["seed"] for r in result["runs"] if r["algo"] == args.algo]
    if not seeds:
        raise SystemExit(f"{args.result}: no run of {args.algo!r}")
    policies = [p for s in seeds if (p := run_dir(runs, args.algo, s) / "policy.safetensors").exists()]
    if len(policies) < len(seeds):  # a run trained on another machine: its checkpoint is not here
        print(f"{args.algo}: {len(seeds) - len(policies)} of {len(seeds)} runs have no checkpoint here, left out")
    if not policies:
        raise SystemExit(f"{args.result}: no checkpoint of {args.algo!r} under {runs}")
    out = coverage_check([str(p) for p in policies], result["protocol"]["eval_seed"], args.ahead)
    for name, c in out.items():
        print(f"{args.algo}, {name} patterns ({len(policies)} policies, {c['steps']} steps): "
              f"{c['ahead']:.3f} of steps > {args.ahead} m ahead, {c['behind']:.3f} > {args.ahead} m behind, "
              f"x in [{c['min']:.2f}, {c['max']:.2f}]")
    return out


if __name__ == "__main__":
    main()
