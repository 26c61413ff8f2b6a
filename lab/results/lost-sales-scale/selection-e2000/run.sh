#!/usr/bin/env bash
# The selection-e2000 protocol (protocol.json beside this file): both runs and the rule on a fresh company.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
tmp="$(mktemp -d)"
cogol situations generate-company --warehouses 4 --skus 250 --days 730 --joins 10 --leaves 10 --seed 20261228 \
  --out "$tmp/company.csv"
# the 750-batch run as shipped when the protocol ran (sha256 7cfcdfb7...); the 2000-batch run replaced it in the
# assets after the result, so it is read from the commit of the result
git show ab42362:cogol_ros/assets/lost_sales_scaled.safetensors > "$tmp/shipped_e750.safetensors"
cp lab/runs/scaled-hindsight/stationary50-e2000-s0/policy.safetensors "$tmp/candidate_e2000.safetensors"
cogol backtest "$tmp/company.csv" cogol_ros/assets/lost_sales_estimated.json "$tmp/shipped_e750.safetensors" \
  "$tmp/candidate_e2000.safetensors" --warehouse-column warehouse --json "$tmp/bt.json"
python - "$tmp/bt.json" "$here/result.json" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
strip = lambda d: {k: v for k, v in d.items() if k not in ("diffs", "series")} if isinstance(d, dict) else d
keep = {"files": r.get("files"), "economics": r.get("economics"), "policies": r["summary"]["policies"],
        "paired": {n: strip(p) for n, p in r["summary"]["paired"].items()}}
json.dump(keep, open(sys.argv[2], "w"), indent=1)
print(json.dumps(keep, indent=1))
PY
rm -rf "$tmp"
