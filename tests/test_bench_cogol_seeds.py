"""bench/bench_cogol_seeds.py: a quick run (2 seeds, 1 env, 1 learning round) gives a table and a JSON line
of positive finite times whose pieces add up, and leaves nothing wrapped behind."""
from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _load():
    spec = importlib.util.spec_from_file_location("bench_cogol_seeds", REPO / "bench" / "bench_cogol_seeds.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_quick_run_reports_consistent_numbers(capsys):
    bench = _load()
    originals = {k: vars(obj)[attr] for k, (obj, attr) in bench.PIECES.items()}
    res = bench.main(["--seeds", "2", "--rounds", "1", "--vae-repeats", "1", "--num-envs", "1",
                      "--vae-pretrain-steps", "2"])
    assert {k: vars(obj)[attr] for k, (obj, attr) in bench.PIECES.items()} == originals
    out = capsys.readouterr().out
    assert json.loads(out.strip().splitlines()[-1])["ratio"] == res["ratio"]
    v = res["training"]["variants"]
    assert v["situational"]["ratio"] == 1.0 and res["ratio"] == v["cogol"]["ratio"]
    for algo, d in v.items():
        parts = d["breakdown_us_per_seed_step"]
        assert math.isclose(sum(parts.values()), d["us_per_seed_step"], rel_tol=1e-9)
        assert all(math.isfinite(x) and x > 0 for k, x in parts.items() if k != "rest"), (algo, parts)
        assert ("vae.update" in parts) == (algo != "situational")
        assert ("relabel" in parts) == (algo == "cogol")
    q = res["vae"]
    assert q["batched_speedup"] > 0 and q["encoder_speedup"] > 0 and q["packed_over_whole"] > 0
    assert q["sequence_length"] == 200
    assert "ratio vs situational" in out and "gru_at_steps" in out
