"""A protocol's jobs as Ray tasks (`Protocol.ray_address`, `cogol reproduce NAME --ray`): a local Ray head on
127.0.0.1, a CI-sized tracking protocol, one worker killed mid-run; Ray reruns its job, which continues from
its runs' last checkpoints, and the results equal the local pool's."""
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

REPO = Path(__file__).resolve().parents[1]
TINY = {"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5, "vae_updates_per_episode": 1,
        "num_offline_per_z": 2, "checkpoint_every_episodes": 1, "sac": {"batch_size": 16}}
PROTOCOL = dict(seeds=(0, 1), algos=("situational", "cogol"), steps=4000, eval_episodes=2, workers=2,
                train_overrides=TINY, hidden=(16, 16))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _task_pids(name: str = "ray::train_and_eval_group") -> list[int]:
    """Worker processes running a job (Ray titles a worker after the task it executes)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "cmdline").read_bytes().replace(b"\0", b" ").startswith(name.encode()):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.timeout(900)
def test_ray_jobs_retry_a_killed_worker_and_equal_the_local_pool(tmp_path):
    ray_bin = Path(sys.executable).parent / "ray"
    port = _free_port()
    temp = Path("/tmp") / f"ray_t{os.getpid()}"  # short: Ray's unix socket paths have a length limit
    head = subprocess.Popen([str(ray_bin), "start", "--head", "--block", "--node-ip-address=127.0.0.1",
                             f"--port={port}", "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats",
                             f"--temp-dir={temp}"], start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    driver = None
    try:
        code = (f"from lab.reproduce import TrackingExperiment, run_tracking\n"
                f"run_tracking({str(tmp_path / 'ray')!r}, TrackingExperiment(ray_address='127.0.0.1:{port}', "
                f"**{PROTOCOL!r}))\n")
        time.sleep(5)  # the head's GCS comes up; ray.init retries its connection meanwhile
        driver = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True)
        runs = tmp_path / "ray" / "runs" / "tracking"
        dirs = [runs / f"{a}_s{s}" for a in PROTOCOL["algos"] for s in PROTOCOL["seeds"]]
        killed = None
        deadline = time.time() + 600
        while killed is None and time.time() < deadline and driver.poll() is None:
            # both jobs have checkpointed and neither has finished: kill one job's worker
            if all((d / "resume.safetensors").exists() and not (d / "train.json").exists() for d in dirs):
                pids = _task_pids()
                if pids:
                    killed = pids[0]
                    os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        out, _ = driver.communicate(timeout=600)
        assert killed is not None, f"no running job to kill; driver output:\n{out[-3000:]}"
        assert driver.returncode == 0, out[-3000:]
    finally:
        if driver is not None and driver.poll() is None:
            driver.kill()
        os.killpg(head.pid, signal.SIGTERM)
        head.wait(timeout=60)
        shutil.rmtree(temp, ignore_errors=True)
    walls = {d.name: json.loads((d / "wall.json").read_text()) for d in dirs}
    resumed = {name for name, w in walls.items() if w["resumed_from_step"] > 0}
    # the killed job's runs (a batched group: both seeds of one algo) continued from a checkpoint
    assert resumed and {n.split("_s")[0] for n in resumed} != set(PROTOCOL["algos"])
    assert all(0 < walls[n]["resumed_from_step"] < PROTOCOL["steps"] for n in resumed)

    from lab.reproduce import TrackingExperiment, run_tracking

    local = run_tracking(tmp_path / "local", TrackingExperiment(**PROTOCOL))
    on_ray = json.loads((tmp_path / "ray" / "tracking.json").read_text())
    assert [(r["algo"], r["seed"]) for r in on_ray["runs"]] == [(r["algo"], r["seed"]) for r in local["runs"]]
    assert [r["per_z"] for r in on_ray["runs"]] == [r["per_z"] for r in local["runs"]]
    assert [r["curve"] for r in on_ray["runs"]] == [r["curve"] for r in local["runs"]]
