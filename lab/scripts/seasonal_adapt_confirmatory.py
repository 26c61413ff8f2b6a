"""Confirmatory (issue 31, items 3 and 5d on the seasonal warehouse): the seasonal learner fine-tuned on a target's
offline record through the known plant, or on paths imagined by COGOL's decoder, against not adapting, by the protocol
in `lab/results/inventory/seasonal-adapt-confirmatory/protocol.json` (committed before this script's first run).

    python lab/scripts/seasonal_adapt_confirmatory.py   # ~10 min here once the models exist; result.json beside it

The models are the five seeds of protocol seasonal-hindsight-confirmatory's arm "learned" (trained, resumed or reused
by its config). The targets and the three ways are those of `seasonal_adapt_check.py`. The script refuses a protocol
that is not committed as it is; `--out` (tests) writes elsewhere, trains tiny stand-in models there and skips that
check.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from seasonal_adapt_check import targets, three_ways  # noqa: E402

from cogol_ros.analysis.stats import paired_difference  # noqa: E402
from cogol_ros.inventory.seasonal_hindsight import (SeasonalHindsightConfig, SeasonalHindsightPolicy,  # noqa: E402
                                                    belief_vae, train)
from lab.protocols import claim_tests, open_protocol, print_claims  # noqa: E402
from lab.reproduce.inventory import InventoryExperiment  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PROTOCOL = ROOT / "lab/results/inventory/seasonal-adapt-confirmatory/protocol.json"
MODELS = ROOT / "lab/results/inventory/seasonal-hindsight-confirmatory/protocol.json"


def model(seed: int, runs: Path, tiny: dict | None) -> Path:
    """The arm "learned" model of `seed` (its protocol's config; `tiny` overrides it, tests)."""
    arm = json.loads(MODELS.read_text())
    cfg = SeasonalHindsightConfig(**{**arm["arms"]["learned"], **(tiny or {}), "seed": int(seed)})
    return train(cfg, runs / f"learned-s{seed}", progress=False)


def main(argv=None) -> int:
    path, protocol, out = open_protocol(__doc__.splitlines()[0], PROTOCOL, argv)
    committed = path.resolve() == PROTOCOL.resolve()
    runs = ROOT / "lab/runs/seasonal-hindsight/seasonal-hindsight-confirmatory" if committed else out.parent / "runs"
    torch.set_num_threads(1)
    vae = belief_vae(ROOT / protocol["belief"])
    found = targets(InventoryExperiment(version="6-confirmatory"))
    keep = protocol.get("only")
    found = {k: v for k, v in found.items() if not keep or k in keep}
    ad = protocol["adapt"]
    per_seed = []
    for seed in protocol["seeds"]:
        base = SeasonalHindsightPolicy.load(model(seed, runs, protocol.get("tiny_models")))
        rows = {}
        for key, (record, z, held_out) in found.items():
            profit, _ = three_ways(base, vae, record, z, held_out, ad["episodes"], protocol["eval_episodes"],
                                   protocol["eval_seed"])
            rows[key] = {k: float(v.mean()) for k, v in profit.items()}
        per_seed.append({"seed": int(seed), "profit": rows})
        pooled = {w: np.mean([r[w] for r in rows.values()]) for w in ("none", "plant", "imagined")}
        print(f"seed {seed}: " + ", ".join(f"{w} {v:.2f}" for w, v in pooled.items()), flush=True)
    pooled = {w: [float(np.mean([r[w] for r in s["profit"].values()])) for s in per_seed]
              for w in ("none", "plant", "imagined")}
    tested = claim_tests([(c, pooled[c["arm"]], pooled[c["reference"]]) for c in protocol["claims"]])
    plant_vs_imagined = {k: v for k, v in paired_difference(pooled["plant"], pooled["imagined"]).items()}
    result = {"protocol": protocol["protocol"], "targets": list(found), "pooled": pooled, "per_seed": per_seed,
              "claims": tested, "plant_minus_imagined": plant_vs_imagined}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print_claims(tested, "profit per episode", "seeds", 2)
    print(f"plant - imagined (reported, not tested): {plant_vs_imagined['mean']:+.2f} "
          f"[{plant_vs_imagined['ci95'][0]:+.2f}, {plant_vs_imagined['ci95'][1]:+.2f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
