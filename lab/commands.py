"""`cogol reproduce` and `cogol stats`: the lab's subcommands, registered with the `cogol` CLI through the
`cogol.commands` entry points (pyproject.toml), so the library's CLI imports nothing of the lab."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from cogol_ros.cli import parse_kv


def cmd_reproduce(a: argparse.Namespace) -> int:
    from lab.reproduce.experiments import EXPERIMENTS, reproduce

    given = {"workers": a.workers, "eval_episodes": a.eval_episodes, "steps": a.steps,
             "seeds": None if a.seeds is None else tuple(int(s) for s in a.seeds.split(",")),
             "ray_address": a.ray, "env_kwargs": parse_kv(a.env_arg) or None, "checkpoint": a.checkpoint}
    result, out = reproduce(a.name, a.out, a.protocol, **{k: v for k, v in given.items() if v is not None})
    for line in EXPERIMENTS[a.name].lines(result):
        print(line)
    print(f"wrote {out / (a.name + '.json')} and .png in {result.get('wall_seconds', 0):.0f} s")
    return 0


def add_reproduce(sub) -> None:
    """`cogol reproduce NAME`: an experiment of docs/results.md."""
    r = sub.add_parser("reproduce", help="run an experiment of docs/results.md (JSON + PNG)")
    r.add_argument("name", choices=["tracking", "belief", "cheetah", "inventory", "deploy", "theory", "lost-sales",
                                    "lost-sales-learned", "lost-sales-offline"])
    r.add_argument("--out", default="out/reproduce",
                   help="results go into OUT/NAME/<protocol>/ (a protocol changed by --steps, --seeds ...: "
                        "<protocol>+steps=N...)")
    r.add_argument("--seeds", default=None, help="comma separated (default: the experiment's protocol)")
    r.add_argument("--steps", type=int, default=None, help="training budget per run (default: the protocol's)")
    r.add_argument("--protocol", default=None, metavar="NAME",
                   help="one of the experiment's named protocols (VERSIONS of its class; default: the latest; "
                        "docs/results.md names the one of each figure)")
    r.add_argument("--workers", type=int, default=None, help="training runs in parallel (default 2)")
    r.add_argument("--ray", default=None, metavar="ADDRESS|auto",
                   help="run the training jobs as Ray tasks on this cluster (pip install 'cogol-ros[ray]')")
    r.add_argument("--eval-episodes", type=int, default=None)
    r.add_argument("--env-arg", action="append", metavar="NAME=VALUE",
                   help="tracking, cheetah, inventory: an environment keyword argument (e.g. num_skus=3)")
    r.add_argument("--checkpoint", default=None, help="belief, deploy: default the shipped tracking COGOL policy")
    r.set_defaults(func=cmd_reproduce)


def cmd_stats(a: argparse.Namespace) -> int:
    from cogol_ros.analysis.stats import experiment_summary, format_paired
    from lab.reproduce.console import confirmatory_claims

    path = Path(a.result)
    result = json.loads(path.read_text())
    if "runs" not in result or "test_z" not in result:
        raise ValueError(f"{path}: not a per-z experiment result (tracking, cheetah): no runs/test_z")
    summary = experiment_summary(result)
    print(f"{path}: {summary['seeds']} seeds; a claim holds where both 95% intervals exclude 0")
    print(format_paired(summary))
    for name, per_algo in summary["iqm"].items():
        print(f"IQM over the {name} z: " + ", ".join(f"{k} {v['iqm']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]"
                                                  for k, v in per_algo.items()))
    for line in confirmatory_claims({"summary": summary}):  # a confirmatory protocol's claims, as listed before its run
        print(line)
    if a.write:
        result["summary"] = summary
        path.write_text(json.dumps(result, separators=(",", ":")))
        print(f"wrote the summary into {path}")
    return 0


def add_stats(sub) -> None:
    """`cogol stats RESULT`: paired differences and IQM of a result file."""
    st = sub.add_parser("stats", help="paired per-seed differences and IQM of an experiment's result JSON")
    st.add_argument("result", help="e.g. lab/results/tracking/confirmatory/tracking.json")
    st.add_argument("--write", action="store_true", help="store the summary in the result file")
    st.set_defaults(func=cmd_stats)
