"""The shipped lost-sales agent files on the 16 benchmark instances of Lyu, Zhang & Xin (2024): how many of the 64
cells (instance x T) each is above the best published online method, as `lost-sales-learned` counts them.

Each agent runs from a cold start on the lyu16 protocol's cold-start demand (`lost_sales_learned.cold_matrix`: the
same trajectories as the committed rules, common random numbers), through the lost-sales env with censored sales,
in the layout the agent file names (the scale-free files: lead times to 30, no order cap). A cell counts when the
agent's 95% lower bound of mean profit per period over the first T periods is above the published figure; beside it
the ratio to CBS tuned with the true demand (the committed lyu16 rule rows, the same trajectories). One JSON per
(agent, instance) under `--out`/parts is reused while its config matches (resumable; a local cache, git-ignored), and
`--out`/cells.json sums them up, keeping the agents an earlier run summed.

    python lab/scripts/benchmark_cells.py --agent scaled=cogol_ros/assets/lost_sales_scaled.safetensors \\
        --agent estimated-rule=cogol_ros/assets/lost_sales_estimated.json --out lab/results/lost-sales-scale/benchmark
"""
from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.inventory.agent_files import load_agent_file
from cogol_ros.inventory.lost_sales_benchmark import INSTANCES, instance
from lab.reproduce.lost_sales import Z95, LostSalesExperiment
from lab.reproduce.lost_sales_learned import RULES_DIR, cold_matrix, load_rules, run_policy


def agent_env_kwargs(agent) -> dict[str, Any]:
    """The env layout an agent file was made for (its max_lead_time and max_order), censored sales."""
    kw = dict(agent.meta.get("env_kwargs") or {})
    return {k: kw[k] for k in ("max_lead_time", "max_order") if k in kw} | {"observation": "censored"}


def score_instance(path: str, name: str, iid: str, trajectories: int) -> dict[str, Any]:
    """One agent file on one instance: per T, mean profit per period and its standard error, the published online
    figure, CBS-true's mean, and whether the cell counts."""
    exp = LostSalesExperiment()
    inst = instance(iid)
    demand = cold_matrix(inst, exp, list(INSTANCES).index(iid))[:trajectories]
    agent = load_agent_file(path, num_streams=len(demand))
    t0 = time.perf_counter()
    run = run_policy(agent, inst, demand, agent_env_kwargs(agent), exp.horizons)
    committed = load_rules(RULES_DIR, iid)["cold_start_profit"]
    cells = {}
    for h in exp.horizons:
        x = run["profit_prefix"][h]
        mean, se = float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)))
        row = committed[str(h)]
        pub = row["published_online"]
        cells[str(h)] = {"mean": mean, "se": se, "published_online": pub, "cbs_true": row["cbs_true"],
                         "relative_to_cbs_true": mean / row["cbs_true"],
                         "above_published": None if pub is None else bool(mean - Z95 * se > pub)}
    return {"agent": name, "instance": iid, "cells": cells, "wall_seconds": time.perf_counter() - t0}


def _digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _compact(x):
    """Figures at 6 significant digits: the summary stays small (tracked results are budgeted), the table unchanged."""
    if isinstance(x, float):
        return float(f"{x:.6g}")
    if isinstance(x, dict):
        return {k: _compact(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_compact(v) for v in x]
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", action="append", required=True, help="NAME=FILE (a lost-sales rule or model file)")
    ap.add_argument("--out", default="lab/results/lost-sales-scale/benchmark")
    ap.add_argument("--trajectories", type=int, default=LostSalesExperiment().trajectories,
                    help="cold-start trajectories per instance (the protocol's: all of them)")
    ap.add_argument("--instances", default=",".join(INSTANCES))
    a = ap.parse_args(argv)
    agents = dict(x.split("=", 1) for x in a.agent)
    out = Path(a.out)
    for name, path in agents.items():
        config = {"file": path, "sha256": _digest(path), "trajectories": a.trajectories}
        for iid in a.instances.split(","):
            part = out / "parts" / name / f"{iid}.json"
            saved = json.loads(part.read_text()) if part.exists() else None
            if saved is None or saved.get("config") != config:
                saved = score_instance(path, name, iid, a.trajectories) | {"config": config}
                part.parent.mkdir(parents=True, exist_ok=True)
                part.write_text(json.dumps(saved, separators=(",", ":")))
                print(f"{name} {iid}: {saved['wall_seconds']:.0f} s", flush=True)
    summary = {"command": "python lab/scripts/benchmark_cells.py --agent NAME=FILE (one per agent; --trajectories)",
               "agents": {}}
    if (out / "cells.json").exists():  # agents summed up by earlier runs (their parts are a local cache, not kept)
        summary["agents"].update(json.loads((out / "cells.json").read_text())["agents"])
    for folder in sorted((out / "parts").iterdir()):  # every agent scored into this folder
        parts = [json.loads(f.read_text()) for f in sorted(folder.glob("*.json"))]
        rows = {p["instance"]: p["cells"] for p in parts}
        every = [c for cells in rows.values() for c in cells.values()]
        counted = [c for c in every if c["above_published"] is not None]
        ratios = [c["relative_to_cbs_true"] for c in every]
        s = summary["agents"][folder.name] = {
            "file": parts[0]["config"]["file"], "trajectories": parts[0]["config"]["trajectories"],
            "instances": len(rows), "cells": len(counted),
            "cells_above_published": sum(c["above_published"] for c in counted),
            "relative_to_cbs_true": {"min": min(ratios), "mean": float(np.mean(ratios))}, "per_instance": rows}
        print(f"{folder.name}: above the best published online method in {s['cells_above_published']} of {s['cells']} "
              f"cells ({s['instances']} instances, {s['trajectories']} trajectories); profit / CBS-true min "
              f"{s['relative_to_cbs_true']['min']:.3f}, mean {s['relative_to_cbs_true']['mean']:.3f}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "cells.json").write_text(json.dumps(_compact(summary), separators=(",", ":")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
