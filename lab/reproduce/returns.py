"""The common part of the returns experiments (tracking, cheetah): train every run of a protocol, as tuned, and
tabulate its returns per training and test z."""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from lab.reproduce.runs import Protocol, seed_table, train_runs, z_key
from lab.reproduce.tuning import tuned_protocol


def returns_per_z(exp: Protocol, out_dir: str | Path) -> dict[str, Any]:
    """Train every run of `exp` under out_dir and tabulate its returns per training and test z: the
    common part of the returns experiments (`train_z`, `test_z`, `table` with test and train pooled,
    `runs`, the time it started, and `tuning`: the tuning stage's result where the protocol has one, run
    first into out_dir/tuning/)."""
    from cogol_ros.envs import get_spec

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tuned_exp, tuned = tuned_protocol(exp, out)
    runs = train_runs(tuned_exp, out)
    spec = get_spec(exp.env, **exp.env_kwargs)
    train_z = [z_key(z) for z in spec.z_set("train")]
    test_z = [z_key(z) for z in spec.z_set("test")]
    table = seed_table(runs, exp.algos, train_z + test_z, {"test_pooled": test_z, "train_pooled": train_z})
    return {"train_z": train_z, "test_z": test_z, "table": table, "runs": runs, "t0": t0, "tuning": tuned,
            "kl_weight": tuned_exp.kl_weight}
