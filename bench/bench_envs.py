"""Environment steps per second: single env, batched (N envs), and raw mujoco.mj_step on the same model.

    .venv/bin/python bench/bench_envs.py [--seconds 1.0] [--num-envs 64]

Ratios are against the raw MuJoCo steps measured in the same run (one env step = frame_skip mj_steps),
so the numbers carry across machines. Inventory has no MuJoCo model: its raw column is empty.
"""
from __future__ import annotations

import argparse
import json
import time

import mujoco
import numpy as np

import cogol_ros.envs as envs


def timed(fn, seconds: float) -> float:
    """Calls of fn per second over about `seconds`."""
    fn()
    n, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        fn()
        n += 1
    return n / elapsed


def bench_env(name: str, num_envs: int, seconds: float) -> dict:
    rng = np.random.default_rng(0)
    single = envs.make_vec(name, num_envs=1)
    single.reset(seed=0)
    a1 = rng.uniform(single.single_action_space.low, single.single_action_space.high, (1, single.spec_.action_dim))
    batch = envs.make_vec(name, num_envs=num_envs)
    batch.reset(seed=0)
    an = rng.uniform(batch.single_action_space.low, batch.single_action_space.high, (num_envs, batch.spec_.action_dim))
    out = {"env": name, "single_steps_per_s": timed(lambda: single.step(a1), seconds),
           "batched_steps_per_s": num_envs * timed(lambda: batch.step(an), seconds), "num_envs": num_envs}
    model = getattr(single, "model", None)
    if model is not None:
        frame_skip = getattr(__import__(type(single).__module__, fromlist=["FRAME_SKIP"]), "FRAME_SKIP")
        d = mujoco.MjData(model)
        raw = timed(lambda: mujoco.mj_step(model, d, nstep=frame_skip), seconds)
        out["raw_mj_step_env_steps_per_s"] = raw
        out["single_vs_raw"] = out["single_steps_per_s"] / raw
        out["batched_vs_raw"] = out["batched_steps_per_s"] / raw
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=1.0)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--envs", default=",".join(envs.ENVS))
    a = p.parse_args()
    rows = [bench_env(n, a.num_envs, a.seconds) for n in a.envs.split(",")]
    print(f"{'env':>14} {'single/s':>10} {'batched/s':>11} {'raw mj/s':>10} {'single/raw':>10} {'batch/raw':>10}")
    for r in rows:
        raw = r.get("raw_mj_step_env_steps_per_s")
        print(f"{r['env']:>14} {r['single_steps_per_s']:10.0f} {r['batched_steps_per_s']:11.0f} "
              f"{raw if raw else float('nan'):10.0f} {r.get('single_vs_raw', float('nan')):10.2f} "
              f"{r.get('batched_vs_raw', float('nan')):10.2f}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
