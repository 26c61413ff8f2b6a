"""Training runs of an experiment: every (algo, seed) under one protocol, trained in parallel processes,
each evaluated per z with fixed evaluation seeds; an interrupted experiment re-run trains only what is
missing (a finished run is one whose saved config equals the protocol's and whose history is complete).

With `Protocol.batch_seeds` (the default) the seeds of one algorithm are one job, trained as one run of
`cogol_ros.learn.trainer.Trainer` (one model with a seed axis: several times a solo run's SAC updates per
second at the protocols' sizes, bench/bench_seeds.py); each seed still writes its own run folder, as a solo
run does."""
from __future__ import annotations

import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lab.reproduce.results import portable


@dataclass
class Protocol:
    """What every training run of an experiment shares. Fixed before any result is seen."""

    env: str = "tracking"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    algos: tuple[str, ...] = ("situational", "cogol-no-offdyn", "cogol", "oracle")
    steps: int = 40_000
    hidden: tuple[int, ...] = (128, 128)
    eval_episodes: int = 10
    eval_seed: int = 10_000
    eval_sets: tuple[str, ...] = ("train", "test")
    """z sets every trained policy is evaluated on (returns per z)."""
    workers: int = 2
    """Training jobs in parallel (one torch thread each)."""
    ray_address: str | None = None
    """Run the jobs as Ray tasks on this cluster ("auto", or HOST:PORT of a head) instead of a local process
    pool; results are the same (each job is the same function on the same inputs)."""
    batch_seeds: bool = True
    """Train the seeds of an algorithm as one batched model, one job per algorithm (False: one solo job
    per (algo, seed); each seed's run equals its solo run within float rounding, which training then
    amplifies, so per-seed results differ from the solo path's like a re-run on another BLAS would)."""
    seeds_per_job: int | None = None
    """With `batch_seeds`: at most this many seeds in one batched job (None: `seed_groups`' split alone). A job
    that cannot finish within a working session is lost when the next one starts on a fresh machine (the ignored
    checkpoints stay behind); a finished job's results are committed. Like `batch_seeds`, it changes which seeds
    train together, so a protocol fixes it."""
    kl_weight: float | None = None
    """The context VAE's KL weight in this protocol's runs; None leaves it to the trainer (VAEConfig's default).
    A `vae` entry of train_overrides wins."""
    decoder: str | None = None
    """The context VAE's decoder ("gaussian", "mixture": `cogol_ros.learn.vae.DECODERS`), chosen per env before
    the protocol runs; None leaves it to the trainer (gaussian). A `vae` entry of train_overrides wins."""
    vae_fields: dict[str, Any] = field(default_factory=dict)
    """Further VAEConfig fields of this protocol's runs (e.g. reconstruction_steps), over the env's; {}: none. A `vae`
    entry of train_overrides wins."""
    gamma: float | None = None
    """SAC's discount in this protocol's runs; None leaves it to SACConfig (0.99). A `sac` entry of
    train_overrides wins."""
    version: str = ""
    """Which of the experiment's named protocols (`VERSIONS` of its class) this is; written into the result."""
    run_checks: str | None = None
    """"module:function" (policy path, protocol dict) -> dict: what the experiment's assembly needs of a run's
    checkpoint, computed when the run is evaluated and kept in its stored result ("checks"), so that a committed
    result stands on a fresh clone without its ignored checkpoint (a protocol longer than a session resumes on a
    fresh machine without training its finished runs again). None: the assembly loads the checkpoints, so a stored
    result stands only beside its checkpoint. It changes no run or score."""
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra TrainConfig fields (tests use tiny budgets)."""
    cogol_offline: str | None = None
    """Offline test-situation file for the algorithms that use offline data (`cogol`; None: generated
    from the env's test z set)."""
    per_algo: dict[str, dict[str, Any]] = field(default_factory=dict)
    """TrainConfig overrides of one algorithm over the shared ones (its own discount, entropy target, update
    ratio; a `sac` entry merges into SAC's). A protocol with `tuning` gets them from its tuning stage."""
    tuning: Any = None
    """The fair tuning stage run before the protocol's runs (`lab.reproduce.tuning.TuningRule`: the
    same candidates, budget and rule for every algorithm, on a held-out pattern of its own training set);
    its choices become `per_algo`. None: no tuning stage."""
    kl_choice: str | None = None
    """Where the KL weight comes from when it was chosen by a rule before the protocol's run: "FILE#RULE", a
    `lab/scripts/relabel_check.py` result (relative to the repository) and the rule whose pick (its `choice[RULE]`,
    a variant setting vae.kl_weight) becomes `kl_weight` (`tuning.chosen_kl`). None: `kl_weight` as written."""
    claims: tuple[dict[str, Any], ...] = ()
    """The claims of a confirmatory protocol, listed before its run: {"name", "a", "b", "where", "scale"}
    (`cogol_ros.analysis.stats.confirmatory_summary`, Holm over all of them, into `summary.confirmatory`).
    Empty: an exploratory protocol."""


def versioned(cls, version: str | None = None, **given):
    """The protocol `version` of experiment class `cls` (a key of `cls.VERSIONS`: field values over the
    class's defaults, which are its protocol `BASE`; None: its `HEADLINE`, the one docs/results.md's summary
    quotes), with `given` fields (a CLI's --seeds,
    --steps ...) on top. Earlier protocols stay runnable by name, so each figure's command reproduces it."""
    versions = getattr(cls, "VERSIONS", {})
    if not versions:
        if version:
            raise ValueError(f"{cls.__name__} has one protocol only (no named versions), got {version!r}")
        return cls(**given)
    name = version or cls.HEADLINE
    if name not in versions:
        raise ValueError(f"{cls.__name__}: unknown protocol {name!r}; known: {', '.join(versions)}")
    return cls(**{**versions[name], "version": name, **given})


def z_key(z) -> str:
    """A z row as a table key: "1.5" or "0.5,0.05"."""
    return ",".join(f"{float(v):g}" for v in np.atleast_1d(z))


def train_config(algo: str, seed: int, exp: dict[str, Any]):
    from cogol_ros.learn.agent_input import algorithm
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, vae_settings

    overrides = dict(exp["train_overrides"])
    own = dict((exp.get("per_algo") or {}).get(algo, {}))
    if "sac" in own:
        overrides["sac"] = {**overrides.get("sac", {}), **own.pop("sac")}
    overrides.update(own)
    gamma = {} if exp.get("gamma") is None else {"gamma": float(exp["gamma"])}
    sac = SACConfig(**{"hidden": tuple(exp["hidden"]), **gamma, **overrides.pop("sac", {})})
    if exp.get("env_kwargs"):
        overrides["env_kwargs"] = dict(exp["env_kwargs"])
    if algorithm(algo).uses_vae and "vae" not in overrides:
        vae = vae_settings(exp["env"], exp.get("env_kwargs") or {}, exp.get("kl_weight"), exp.get("decoder"),
                           **(exp.get("vae_fields") or {}))
        if vae:
            overrides["vae"] = vae
    if algorithm(algo).offline_data and exp.get("cogol_offline"):
        overrides["offline_situations"] = exp["cogol_offline"]
    return TrainConfig(env=exp["env"], algo=algo, total_steps=exp["steps"], seed=seed, sac=sac, **overrides)


def _by_file_name(config: dict[str, Any]) -> dict[str, Any]:
    """`config` with its offline situation file named by file name only: the protocol writes that file into its own
    folder from its own seeds, so a clone elsewhere (another absolute path) holds the same data."""
    path = config.get("offline_situations")
    return {**config, "offline_situations": Path(path).name} if isinstance(path, str) else config


def _same_config(cfg, saved_config: dict[str, Any]) -> bool:
    """A saved run's config is the protocol's (its VAE config aside where the protocol leaves it to the
    trainer; a field the saved config or its VAE config lacks, written before the field existed, must hold its
    default)."""
    from dataclasses import asdict

    from cogol_ros.learn.vae import VAEConfig

    want = _by_file_name(json.loads(json.dumps(cfg.to_dict(), default=str)))
    saved = {k: v for k, v in _by_file_name(saved_config).items() if not (k == "vae" and want["vae"] is None)}
    if isinstance(saved.get("vae"), dict):  # the same rule one level down: VAEConfig fields added since
        vae_defaults = json.loads(json.dumps(asdict(VAEConfig(situation_dim=1)), default=str))
        saved["vae"] = {**{k: v for k, v in vae_defaults.items() if k != "situation_dim"}, **saved["vae"]}
    defaults = json.loads(json.dumps(type(cfg)().to_dict(), default=str))
    absent_ok = all(k == "vae" or want[k] == defaults.get(k) for k in set(want) - set(saved))
    return saved == {k: v for k, v in want.items() if k in saved} and absent_ok


def _finished(cfg, run_dir: Path) -> bool:
    if not ((run_dir / "train.json").exists() and (run_dir / "policy.safetensors").exists()):
        return False
    history = json.loads((run_dir / "train.json").read_text())
    return _same_config(cfg, history["config"]) and history["history"][-1]["step"] >= cfg.total_steps


EVAL_FIELDS = ("env", "env_kwargs", "eval_sets", "eval_episodes", "eval_seed")
"""The protocol fields a run's evaluation depends on (with its training config: what a stored result must match)."""


def result_path(run_dir: Path) -> Path:
    """Where a run's evaluated result is kept: beside the ignored runs/ folder that holds its checkpoints, so it is
    committed (<parent of runs>/run_results/<the run's path under runs>.json), and a fresh clone re-trains only the
    runs without one."""
    run_dir = Path(run_dir)
    runs = next((p for p in run_dir.parents if p.name == "runs"), None)
    if runs is None:
        return run_dir.parent / "run_results" / f"{run_dir.name}.json"
    return runs.parent / "run_results" / run_dir.relative_to(runs).with_suffix(".json")


def _eval_settings(exp: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps({k: exp.get(k) for k in EVAL_FIELDS}, default=list))


def stored_result(cfg, run_dir: Path, exp: dict[str, Any]) -> dict[str, Any] | None:
    """The run's stored evaluation (`result_path`) when it was made with this training config and these evaluation
    settings, else None."""
    path = result_path(run_dir)
    if not path.exists():
        return None
    saved = json.loads(path.read_text())
    if not _same_config(cfg, saved["config"]) or saved["eval"] != _eval_settings(exp):
        return None
    # the checkpoint of this clone's run folder, wherever the result was written (files before 2026-12-22 hold the
    # absolute path of the machine that trained them)
    return {**saved["result"], "policy": str(Path(run_dir) / "policy.safetensors"), "trained_now": False}


def store_result(cfg, run_dir: Path, exp: dict[str, Any], result: dict[str, Any]) -> None:
    path = result_path(run_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    from cogol_ros.learn.checkpoint import atomic_write_bytes

    # a committed file names the checkpoint by its file name in the run folder, not by a path of the machine that trained it
    # and its input files relative to its folder (the eval settings stay as they are: `stored_result` compares them)
    config, result = (portable(json.loads(json.dumps(d, default=str)), path.parent) for d in (cfg.to_dict(), result))
    doc = {"config": config, "eval": _eval_settings(exp), "result": {**result, "policy": "policy.safetensors"}}
    atomic_write_bytes(path, json.dumps(doc, separators=(",", ":")).encode())


def _resume_steps(cfg, run_dir: Path) -> set[int]:
    """Steps of the run's checkpoints (its resume file and a batched run's next one) that can continue the
    protocol's run."""
    from cogol_ros.learn import checkpoint

    steps = set()
    for name in ("resume.safetensors", checkpoint.NEXT_RESUME):
        if (run_dir / name).exists():
            try:
                meta = checkpoint.load_resume(run_dir / name)[1]
            except checkpoint.CheckpointError:
                continue
            if _same_config(cfg, meta["config"]):
                steps.add(int(meta["steps"]))
    return steps


def runs_folder(out: str | Path, env: str) -> Path:
    """Where a protocol whose results go to `out` keeps its runs of `env` (`train_runs`)."""
    return Path(out) / "runs" / env


def run_dir(runs: str | Path, algo: str, seed: int) -> Path:
    """The folder of one run (its checkpoint, its stored result) in a `runs_folder`."""
    return Path(runs) / f"{algo}_s{seed}"


def train_and_eval_group(job: tuple[str, tuple[int, ...], dict, str]) -> list[dict[str, Any]]:
    """Train (or reuse) the runs of one algorithm's seeds, the unfinished ones as one run, and evaluate each
    per z of the protocol's eval sets."""
    import torch

    torch.set_num_threads(1)
    from cogol_ros.learn.trainer import Trainer

    algo, seeds, exp, out = job
    cfgs = {s: train_config(algo, s, exp) for s in seeds}
    dirs = {s: run_dir(out, algo, s) for s in seeds}
    # a stored result stands for the run where its checkpoint is there, the caller needs only the scores (the
    # tuning stage) or the protocol keeps what its checks need in the result (`Protocol.run_checks`); otherwise a
    # protocol's own runs keep their checkpoints for the checks that load them
    stored = {s: stored_result(cfgs[s], dirs[s], exp)
              if exp.get("scores_only") or exp.get("run_checks") or (dirs[s] / "policy.safetensors").exists()
              else None for s in seeds}
    todo = [s for s in seeds if stored[s] is None and not _finished(cfgs[s], dirs[s])]
    # an interrupted job (a killed process, a retried Ray task) continues from its runs' last checkpoints
    common = set.intersection(*(_resume_steps(cfgs[s], dirs[s]) for s in todo)) if todo else set()
    resume, resumed_from = bool(common), max(common, default=0)
    wall = 0.0
    if todo:
        folders = [dirs[s] for s in todo]
        trainer = Trainer.resume(folders) if resume else Trainer(cfgs[todo[0]], folders, seeds=todo)
        trainer.run(progress=False, tensorboard=False)
        wall = trainer.train_seconds / len(todo)  # a group's time over all its resumed segments, shared by its seeds
    for s in todo:
        (dirs[s] / "wall.json").write_text(json.dumps({"train_seconds": wall, "trained_with_seeds": todo,
                                                        "resumed_from_step": resumed_from}))
    results = []
    for s in seeds:
        if stored[s] is not None:
            results.append(stored[s])
            continue
        results.append(_evaluate(algo, s, exp, dirs[s], wall if s in todo else None, s in todo))
        if exp.get("run_checks"):
            results[-1]["checks"] = run_checks_of(exp)(results[-1]["policy"], exp)
        store_result(cfgs[s], dirs[s], exp, results[-1])
    return results


def run_checks_of(exp: dict[str, Any]):
    """The function `exp["run_checks"]` names ("module:function")."""
    import importlib

    module, _, name = exp["run_checks"].partition(":")
    return getattr(importlib.import_module(module), name)


def _evaluate(algo: str, seed: int, exp: dict, run_dir: Path, wall: float | None, trained_now: bool) -> dict[str, Any]:
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import evaluate_policy
    from cogol_ros.learn.policy import Policy

    path = run_dir / "policy.safetensors"
    if not trained_now and (run_dir / "wall.json").exists():  # reused: the wall time measured when it was trained
        wall = json.loads((run_dir / "wall.json").read_text())["train_seconds"]
    spec = get_spec(exp["env"], **exp.get("env_kwargs", {}))
    policy = Policy.load(path)
    per_z = {}
    for name in exp.get("eval_sets", ("train", "test")):
        res = evaluate_policy(policy, exp["env"], spec.z_set(name), episodes=exp["eval_episodes"],
                              seed=exp["eval_seed"], env_kwargs=exp.get("env_kwargs"))
        per_z.update({z_key(r["z"]): r["mean"] for r in res["per_z"]})
    history = json.loads((run_dir / "train.json").read_text())["history"]
    return {"algo": algo, "seed": seed, "per_z": per_z, "train_seconds": wall, "trained_now": trained_now,
            "policy": str(path),
            "curve": [[h["step"], h["return"]] for h in history]}


def seed_groups(exp: Protocol) -> list[tuple[int, ...]]:
    """The seed groups each algorithm's jobs train: all its seeds in one batched job with
    `exp.batch_seeds` (split into contiguous groups where there are fewer algorithms than workers, so
    that every worker has a job, and into more where `exp.seeds_per_job` caps a job's seeds), else one job per seed."""
    seeds = tuple(exp.seeds)
    if not exp.batch_seeds:
        return [(s,) for s in seeds]
    k = min(len(seeds), max(1, -(-exp.workers // len(exp.algos))))
    if exp.seeds_per_job:
        k = max(k, -(-len(seeds) // exp.seeds_per_job))
    bounds = [len(seeds) * i // k for i in range(k + 1)]
    return [seeds[a:b] for a, b in zip(bounds[:-1], bounds[1:])]


def die_with_parent() -> None:
    """A pool worker's initializer: the kernel sends it SIGTERM when the process that spawned it dies (Linux
    prctl PR_SET_PDEATHSIG), so a killed `cogol reproduce` leaves no worker training on into its run folders."""
    import ctypes
    import signal
    import sys

    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG = 1


def process_pool(workers: int):
    """The spawned process pool the experiments train in (see `die_with_parent`)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=die_with_parent)


def train_runs(exp: Protocol, out: Path) -> list[dict[str, Any]]:
    """Every (algo, seed) of the protocol, in that order; run folders under out/runs/<env>/; one job per
    (algo, seed group of `seed_groups`), in a local process pool or, with `exp.ray_address`, as Ray tasks."""
    jobs = [(a, g, asdict(exp), str(runs_folder(out, exp.env))) for a in exp.algos for g in seed_groups(exp)]
    if exp.ray_address:
        return [r for rs in ray_map(exp.ray_address, jobs) for r in rs]
    if exp.workers > 1 and len(jobs) > 1:
        # spawned, not forked: the caller may hold threads (DDS, Ray, OpenMP) that a forked child inherits
        # half-copied, which crashed the pool's workers in a test process that had run rclpy and Ray
        with process_pool(exp.workers) as pool:
            return [r for rs in pool.map(train_and_eval_group, jobs) for r in rs]
    return [r for j in jobs for r in train_and_eval_group(j)]


RAY_MAX_RETRIES = 3
"""Times Ray reruns a job whose worker died (the rerun continues from the runs' last checkpoints)."""


def ray_map(address: str, jobs: list[tuple]) -> list[list[dict[str, Any]]]:
    """Run `train_and_eval_group` on each job as a Ray task (one CPU each) on the cluster at `address`
    ("auto": the one this machine belongs to); results in job order. The nodes need this package: a local
    cluster gets the driver's copy on its PYTHONPATH; run folders are made absolute, so they must be on a
    filesystem every node sees."""
    import ray

    import cogol_ros

    root = str(Path(cogol_ros.__file__).resolve().parents[1])
    if not ray.is_initialized():
        ray.init(address=address, runtime_env={"env_vars": {"PYTHONPATH": root}}, log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(train_and_eval_group)
    jobs = [(a, g, exp, str(Path(out).resolve())) for a, g, exp, out in jobs]
    return ray.get([task.remote(j) for j in jobs])


def seed_table(runs: list[dict[str, Any]], algos, z_keys: list[str], pooled: dict[str, list[str]]) -> dict[str, Any]:
    """Per algo: per z the mean over seeds with its 95% bootstrap interval, and for each named set of z in
    `pooled` (e.g. "test_pooled": the test z) the pooled mean (each seed's value is its mean over them)."""
    from cogol_ros.learn.evaluate import bootstrap_ci

    table: dict[str, Any] = {}
    for algo in algos:
        mine = [r for r in runs if r["algo"] == algo]
        per_z = {}
        for z in z_keys:
            v = np.array([r["per_z"][z] for r in mine])
            per_z[z] = {"mean": float(v.mean()), "ci95": bootstrap_ci(v), "seeds": v.tolist()}
        table[algo] = {"per_z": per_z}
        for name, keys in pooled.items():
            v = np.array([np.mean([r["per_z"][z] for z in keys]) for r in mine])
            table[algo][name] = {"mean": float(v.mean()), "ci95": bootstrap_ci(v)}
    return table


def mean_curve(runs: list[dict[str, Any]], algo: str, bins: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Training return against environment steps, binned and averaged over the seeds of `algo`."""
    pts = np.array([p for r in runs if r["algo"] == algo for p in r["curve"]], dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0), np.zeros(0)
    edges = np.linspace(0, pts[:, 0].max() + 1, bins + 1)
    idx = np.digitize(pts[:, 0], edges) - 1
    keep = [i for i in range(bins) if np.any(idx == i)]
    return (np.array([pts[idx == i, 0].mean() for i in keep]), np.array([pts[idx == i, 1].mean() for i in keep]))


def timing(runs: list[dict[str, Any]], wall: float) -> dict[str, Any]:
    """Wall time of this command and the training time of its runs (measured when each was trained)."""
    trained = [r["train_seconds"] for r in runs if r["train_seconds"] is not None]
    return {"wall_seconds": wall, "train_seconds_sum": float(sum(trained)),
            "runs_trained_now": sum(bool(r["trained_now"]) for r in runs), "num_runs": len(runs)}
