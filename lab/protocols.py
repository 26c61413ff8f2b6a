"""What every confirmatory script of the lab does the same way: refuse a protocol file that is not committed as it
is (claims fixed before their results), and test a list of claims with Holm over them."""
from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cogol_ros.analysis.stats import holm, paired_difference

def committed_as_is(path: Path) -> bool:
    """Whether `path` is tracked by the git repository it lies in and has no change against HEAD (False outside a
    repository)."""
    p = Path(path).resolve()
    if not p.is_file():
        return False
    git = ["git", "-C", str(p.parent)]
    tracked = subprocess.run(git + ["ls-files", "--error-unmatch", str(p)], capture_output=True).returncode == 0
    clean = subprocess.run(git + ["diff", "--quiet", "HEAD", "--", str(p)], capture_output=True).returncode == 0
    return tracked and clean


def claim_tests(pairs: Sequence[tuple[dict[str, Any], Sequence[float], Sequence[float]]]) -> list[dict[str, Any]]:
    """Each (claim, a values, b values) as "a > b", paired over its units: mean difference, 95% t and bootstrap
    intervals, two-sided p; Holm over the claims; a claim holds when the mean is > 0, both intervals exclude 0
    and its Holm-adjusted p < 0.05."""
    out = []
    for claim, a, b in pairs:
        r = paired_difference(a, b)
        out.append({**claim, "mean": r["mean"], "ci95": r["ci95"], "ci95_bootstrap": r["ci95_bootstrap"], "p": r["p"],
                    "n": r["n"], "units_better": int(np.sum(np.asarray(r["diffs"]) > 0)), "diffs": r["diffs"]})
    for c, ph in zip(out, holm([c["p"] for c in out])):
        c["p_holm"] = ph
        c["holds"] = bool(c["mean"] > 0 and c["ci95"][0] > 0 and c["ci95_bootstrap"][0] > 0 and ph < 0.05)
    return out


def print_claims(claims: list[dict[str, Any]], measure: str, units: str, digits: int = 3) -> None:
    """One line per tested claim: its mean difference (`measure` says of what), interval, units better, Holm p."""
    for c in claims:
        print(f"{c['name']}: {measure} {c['mean']:+.{digits}f}, 95% [{c['ci95'][0]:+.{digits}f}, "
              f"{c['ci95'][1]:+.{digits}f}], {c['units_better']} of {c['n']} {units} better, Holm p {c['p_holm']:.3g}: "
              f"{'holds' if c['holds'] else 'not established'}")


def open_protocol(description: str, default: Path, argv=None) -> tuple[Path, dict[str, Any], Path]:
    """A confirmatory script's command line: (protocol path, protocol, result path). `--protocol` defaults to
    `default`; without `--out` (tests: a tiny protocol elsewhere) the result goes beside the protocol, which must be
    committed as it is (claims fixed before the results)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--protocol", default=str(default))
    ap.add_argument("--out", default=None, help="result file (default result.json beside the protocol)")
    a = ap.parse_args(argv)
    path = Path(a.protocol)
    if a.out is None and not committed_as_is(path):
        raise SystemExit(f"{path}: commit the protocol as it is before its run (claims fixed before the results)")
    return path, json.loads(path.read_text()), Path(a.out) if a.out else path.with_name("result.json")
