#!/usr/bin/env bash
# The selection-steady-wide protocol (protocol.json beside this file): both runs on a fresh sweep and a fresh company,
# and the decision. Writes result.json beside this file.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../../.." && pwd)"
candidate="${CANDIDATE:-lab/runs/scaled-hindsight/steady-wide-e2000-s0/policy.safetensors}"
tmp="$(mktemp -d)"
cd "$root"
cp cogol_ros/assets/lost_sales_scaled.safetensors "$tmp/shipped.safetensors"
cp "$candidate" "$tmp/candidate.safetensors"
cogol situations generate-company --warehouses 4 --skus 250 --days 730 --joins 10 --leaves 10 --seed 20261229 \
  --out "$tmp/company.csv"
cogol backtest "$tmp/company.csv" cogol_ros/assets/lost_sales_estimated.json "$tmp/shipped.safetensors" \
  "$tmp/candidate.safetensors" --warehouse-column warehouse --json "$tmp/bt.json"
python - "$tmp" "${OUT:-$here/result.json}" <<'PY'
import json, sys
from pathlib import Path

import numpy as np

sys.path.insert(0, "lab/scripts")
import scale_confirmatory as sc  # noqa: E402

from cogol_ros.analysis.stats import paired_difference  # noqa: E402

tmp, out = Path(sys.argv[1]), Path(sys.argv[2])
base = json.loads(Path("lab/results/lost-sales-scale/scale-confirmatory/protocol.json").read_text())
sweep_protocol = {**base, "seed": 20261229, "trajectories": 16,
                  "agents": {"shipped": str(tmp / "shipped.safetensors"), "candidate": str(tmp / "candidate.safetensors")}}
share = {"shipped": [], "candidate": []}
problems = {}
for prob in sc.problems(sweep_protocol):
    r = sc.run_problem(prob, sweep_protocol)
    prof = r["profit_per_period"]
    cbs = np.mean(prof["cbs-true"]["2000"])
    problems[prob["key"]] = {k: float(np.mean(prof[k]["2000"]) / cbs) for k in share}
    for k in share:
        share[k].append(problems[prob["key"]][k])
    print(prob["key"], problems[prob["key"]], flush=True)
sweep = {k: v for k, v in paired_difference(share["candidate"], share["shipped"]).items() if k != "diffs"}
bt = json.loads((tmp / "bt.json").read_text())
company = {n: {k: p[k] for k in ("mean", "se", "ci95", "windows_better", "windows_worse")}
           for n, p in bt["summary"]["paired"].items()}
a = sweep["mean"] > 0 and sweep["ci95"][0] > 0
c, s = company["candidate"], company["shipped"]
b = c["mean"] >= s["mean"] - max(c["se"], s["se"])
result = {"protocol": "selection-steady-wide", "sweep": {"share_of_cbs_true": problems, "candidate_minus_shipped": sweep},
          "company": {"policies": bt["summary"]["policies"], "paired_vs_rule": company},
          "decision": {"a_sweep_better": bool(a), "b_company_holds": bool(b),
                       "ship": "candidate" if a and b else "shipped"}}
out.write_text(json.dumps(result, separators=(",", ":")))
print(json.dumps(result["decision"]), json.dumps(sweep), json.dumps(company))
PY
rm -rf "$tmp"
