"""`cogol reproduce deploy`: a trained policy through the node stack, with test situations from a feed.

Test situation data (sequences of the test z, generated without an agent) is written as a CSV; for each
sequence the full stack runs one lockstep episode (sim_node with an external situation input, a
situation_feed node replaying that sequence, belief_node, policy_node; separate processes over DDS),
and the same episode is evaluated offline (`evaluate_on_sequence`: same checkpoint, seed and
sequence). The claim: the returns are equal, to float precision. The first run is recorded to a bag,
whose per-step rewards are set against the offline ones.
"""
from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cogol_bringup.stack import PATIENT_TIMEOUTS
from cogol_ros import ASSETS
from lab.reproduce.results import write_result

ASSET = ASSETS / "tracking_cogol.safetensors"


@dataclass
class DeployExperiment:
    """One lockstep episode per test sequence. One protocol, "test-z": a sequence per test z of the checkpoint's
    env."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {"test-z": {}}
    BASE: ClassVar[str] = "test-z"
    HEADLINE: ClassVar[str] = "test-z"
    """The protocol the summary of docs/results.md quotes."""

    checkpoint: str = str(ASSET)
    z_set: str = "test"
    per_z: int = 1
    """Sequences per z of the set."""
    seed: int = 100
    """Episode i runs with env seed `seed + i`; the sequences come from `seed + 7919`."""
    domain_id: int | None = None
    """ROS domain of the stack (None: ROS_DOMAIN_ID of the environment)."""
    timeout: float = 300.0
    """Seconds one stack run may take."""
    action_timeout: float = PATIENT_TIMEOUTS["action_timeout"]
    input_timeout: float = PATIENT_TIMEOUTS["input_timeout"]
    """Long waits (`cogol_bringup.stack.PATIENT_TIMEOUTS`): a busy machine slows the loop (lockstep waits)
    instead of forcing safe actions."""
    version: str = BASE


def bag_rewards(bag: Path) -> list[float]:
    """The reward values of a recorded run, in step order (the reward topic's first field)."""
    from cogol_ros.deploy.bag import iter_messages
    from cogol_ros.deploy.contract import stamp_to_ns

    msgs = [(stamp_to_ns(m.msg.header.stamp.sec, m.msg.header.stamp.nanosec), float(m.msg.position[0]))
            for m in iter_messages(bag, ["reward"])]
    return [r for _, r in sorted(msgs)]


def run_deploy(out_dir: str | Path, exp: DeployExperiment | None = None, log=print) -> dict[str, Any]:
    """Run every test sequence through the stack and offline; write deploy.json and deploy.png."""
    from cogol_ros import data
    from cogol_ros.learn.evaluate import evaluate_on_sequence
    from cogol_ros.learn.policy import Policy
    from cogol_bringup.stack import StackConfig, up

    exp = exp or DeployExperiment()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    policy = Policy.load(exp.checkpoint)
    env, env_kwargs = policy.meta["env"], dict(policy.meta.get("env_kwargs", {}))
    test = data.generate(env, exp.z_set, exp.per_z, seed=exp.seed + 7919, **env_kwargs)
    csv = out / "deploy_situations.csv"
    data.save(test, csv)
    rows, bag = [], out / "deploy_bag"
    if bag.exists():  # a bag folder must not exist before recording; this one is ours from a previous run
        import shutil

        shutil.rmtree(bag)
    for i, (z, seq) in enumerate(zip(test.z, test.sequences)):
        seed = exp.seed + i
        cfg = StackConfig(exp.checkpoint, env=env, z=[float(v) for v in z], seed=seed, episodes=1,
                          feed=f"file:{csv}", feed_sequence=i, record=str(bag) if i == 0 else None,
                          namespace="/deploy", domain_id=exp.domain_id, env_kwargs=env_kwargs,
                          action_timeout=exp.action_timeout, input_timeout=exp.input_timeout)
        ros = up(cfg, log=log, timeout=exp.timeout)
        offline = evaluate_on_sequence(policy, env, z, seq, seed=seed, env_kwargs=env_kwargs)
        rows.append({"z": z.tolist(), "seed": seed, "sequence": i, "ros_return": ros["returns"][0],
                     "offline_return": offline["return"], "abs_diff": abs(ros["returns"][0] - offline["return"]),
                     "safe_actions": int(ros["episodes"][0].get("safe_actions", 0))})
        if i == 0:
            first = {"ros": bag_rewards(bag), "offline": offline["rewards"]}
        log(f"sequence {i} (z={z.tolist()}): ROS {rows[-1]['ros_return']:.6f}, offline {offline['return']:.6f}")
    result = {"experiment": "deploy", "protocol": asdict(exp), "env": env,
              "situations_csv": csv.name, "bag": bag.name,  # beside the result: they move with its folder
              "rows": rows, "max_abs_diff": max(r["abs_diff"] for r in rows),
              "first_run_rewards": first, "wall_seconds": time.perf_counter() - t0,
              "machine": {"cpus": os.cpu_count()}}
    write_result(out, result, lambda path: plot_deploy(result, path))
    return result


def plot_deploy(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    x = np.arange(len(rows))
    axes[0].bar(x - 0.2, [r["ros_return"] for r in rows], 0.4, label="node stack (DDS)")
    axes[0].bar(x + 0.2, [r["offline_return"] for r in rows], 0.4, label="offline")
    axes[0].set_xticks(x, [",".join(f"{v:g}" for v in r["z"]) for r in rows])
    axes[0].set(xlabel="test z", ylabel="episode return",
                title=f"returns (max |diff| {result['max_abs_diff']:.1e})")
    axes[0].legend(fontsize=7)
    first = result["first_run_rewards"]
    axes[1].plot(first["offline"], lw=2.5, alpha=0.5, label="offline")
    axes[1].plot(first["ros"], "k--", lw=0.8, label="recorded bag")
    axes[1].set(xlabel="step", ylabel="reward", title="per-step reward, first sequence")
    axes[1].legend(fontsize=7)
    fig.suptitle(f"Deployment on {result['env']}: feed node replaying test situations")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
