"""The COGOL trainer and its variants under one loop and one budget, for the S seeds of a run at once.

What each variant's agent sees and trains on is its entry in `cogol_ros.learn.agent_input.ALGORITHMS`; the
trainer reads it (input parts, VAE, offline data, relabelling, which z set it acts in) and never
branches on an algorithm's name. The VAE of a variant with a belief trains on the offline test
sequences plus the training episodes when it uses offline data (COGOL), else on training-environment
sequences only.

A run is S seeds of one config (a solo run is S = 1; there is no other code path): one `SAC` and one
`VAETrainer` with a leading seed axis act and learn for all of them, while everything else is each
seed's own (`SeedRun`: envs, generators, replay buffer, VAE, situation data, folder). Every random number
of seed s comes from its own generators in the same order whatever S is, so a seed trained with others
equals the seed trained alone up to the rounding of the batched kernels (tests/test_batched.py states
the tolerance), and each seed writes the files a solo run writes (its policy, resume file and train.json).

The loop reads top to bottom: reset each seed's N training environments at each episode boundary (a seed
per episode, so that a resumed run replays exactly), stream the belief, act, step, store the tuple (and its
relabelled copy), update SAC, and at episode ends train the VAE further and write checkpoints.
Episodes of every environment here have a fixed length and never terminate early, so the N
environments end together; the loop relies on it and says so if it is not the case.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from cogol_ros import data
from cogol_ros.learn import checkpoint
from cogol_ros.learn import policy as policy_file
from cogol_ros.learn.agent_input import ALGORITHMS, AgentInput, Algorithm, algorithm
from cogol_ros.learn.belief import StreamingBelief
from cogol_ros.envs import get_spec, make_vec, resolve_env
from cogol_ros.learn.offdyn import full_sequence_beliefs, relabel
from cogol_ros.learn.replay import ReplayBuffer, sample_seeds
from cogol_ros.learn.sac import SAC, SACConfig
from cogol_ros.learn.vae import ContextVAE, VAEConfig, VAETrainer

ALGOS = tuple(ALGORITHMS)


@dataclass
class TrainConfig:
    """One training run. Every field is saved in the checkpoint."""

    env: str = "tracking"
    """Short environment name (tracking, cheetah-goal, inventory, lost_sales)."""
    algo: str = "cogol"
    """An entry of cogol_ros.learn.agent_input.ALGORITHMS (cogol, cogol-no-offdyn, situational, oracle)."""
    total_steps: int = 40_000
    """Environment steps, summed over the parallel environments (the budget shared by all variants)."""
    num_envs: int = 8
    """Training environments stepped as one batch."""
    seed: int = 0
    learning_starts: int = 2_000
    """Environment steps of uniform random actions before SAC updates begin."""
    normalizer_warmup: bool = True
    """The random warm-up steps (steps < learning_starts) update the observation normaliser; False: only
    the steps the agent acts in do (the normaliser then starts from the agent's own visitation)."""
    updates_per_step: float = 0.5
    """SAC gradient updates per environment step."""
    buffer_size: int = 200_000
    """Replay capacity in tuples (relabelled copies count too)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments of the environment (e.g. num_skus for inventory)."""
    offline_situations: str | None = None
    """Offline situation data of the test environments (.npz or .csv). None: generated from the env's
    test z set (num_offline_per_z sequences per z) without running an agent."""
    num_offline_per_z: int = 16
    z_set: str | None = None
    """The z set the training envs draw from; None: the algorithm's ("train", the oracle's "test"). A
    validation protocol trains on part of the training z (tracking's "train_inner") and holds the rest out."""
    offline_z_set: str = "test"
    """The z set the generated offline sequences come from (when `offline_situations` is None): the test
    environments; a validation protocol's held-out z ("val_extrap")."""
    vae_pretrain_steps: int = 500
    """VAE updates on the offline sequences before training starts."""
    vae_updates_per_episode: int = 10
    """Further VAE updates each time the training episodes end."""
    max_vae_sequences: int = 512
    """Training-episode situation sequences kept for VAE training (oldest dropped first)."""
    checkpoint_every_episodes: int = 5
    """Write policy and resume checkpoints every this many episode rounds (and at the end)."""
    sac: SACConfig = field(default_factory=SACConfig)
    vae: VAEConfig | None = None
    """None: defaults for the env's situation dimension."""

    def __post_init__(self):
        algorithm(self.algo)  # a clear error for an unknown name
        self.env, self.env_kwargs = resolve_env(self.env, self.env_kwargs)  # the old spelling: model=lost_sales
        for name, low in (("total_steps", 1), ("num_envs", 1), ("learning_starts", 0), ("buffer_size", 1),
                          ("checkpoint_every_episodes", 1), ("vae_pretrain_steps", 0), ("vae_updates_per_episode", 0),
                          ("num_offline_per_z", 1)):
            if getattr(self, name) < low:
                raise ValueError(f"{name} must be >= {low}, got {getattr(self, name)}")
        if self.updates_per_step < 0:
            raise ValueError(f"updates_per_step must be >= 0, got {self.updates_per_step}")
        if self.offline_situations and not self.algorithm.offline_data:
            users = ", ".join(a.name for a in ALGORITHMS.values() if a.offline_data)
            raise ValueError(f"offline situations are used by {users} only (off-dynamics learning); {self.algo} "
                             "would ignore them")
        known = get_spec(self.env, **self.env_kwargs).z_sets
        for name in ("z_set", "offline_z_set"):
            value = getattr(self, name)
            if value is not None and value not in known:
                raise ValueError(f"{name} {value!r}: {self.env} has the z sets {', '.join(sorted(known))}")
        if isinstance(self.sac, dict):
            self.sac = SACConfig(**self.sac)
        if isinstance(self.vae, dict):
            self.vae = VAEConfig(**self.vae)

    @property
    def algorithm(self) -> Algorithm:
        return algorithm(self.algo)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        return cls(**d)


def vae_settings(env: str, env_kwargs: dict[str, Any], kl_weight: float | None = None,
                 decoder: str | None = None, **fields: Any) -> dict[str, Any] | None:
    """`TrainConfig.vae` for the given KL weight, decoder and other VAEConfig `fields` over VAEConfig's defaults
    (with the env's situation dimension); None when none is given, which leaves the VAE to the trainer's defaults."""
    vae: dict[str, Any] = {k: v for k, v in (("kl_weight", kl_weight), ("decoder", decoder)) if v is not None}
    settable = {f.name for f in dataclasses.fields(VAEConfig)} - {"situation_dim"}  # the env's, not a choice
    unknown = sorted(set(fields) - settable)
    if unknown:
        raise ValueError(f"vae_settings: {', '.join(unknown)} is not a VAEConfig field one may set")
    vae.update(fields)
    if not vae:
        return None
    if "kl_weight" in vae:
        vae["kl_weight"] = float(vae["kl_weight"])
    return {"situation_dim": get_spec(env, **env_kwargs).situation_dim, **vae}


def offline_sequences(cfg: TrainConfig, spec) -> data.SituationData:
    """The off-dynamics data: the user's file, or sequences generated from the test z set."""
    if cfg.offline_situations:
        d = data.load(cfg.offline_situations, expected_channels=spec.situation_names, env=cfg.env)
    else:
        d = data.generate(cfg.env, cfg.offline_z_set, cfg.num_offline_per_z, spec.episode_length, seed=cfg.seed + 10_007,
                          **cfg.env_kwargs)
    return d


def seed_configs(cfg: TrainConfig, seeds: Sequence[int]) -> list[TrainConfig]:
    """One independent copy of `cfg` per seed."""
    return [TrainConfig.from_dict({**json.loads(json.dumps(cfg.to_dict(), default=list)), "seed": int(s)})
            for s in seeds]


def _folders(out_dir: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Path]:
    return [Path(out_dir)] if isinstance(out_dir, (str, os.PathLike)) else [Path(d) for d in out_dir]


@dataclass
class SeedRun:
    """One seed's own part of a run: nothing in it is shared with the run's other seeds."""

    cfg: TrainConfig
    """The run's config with this seed."""
    out: Path
    """Its folder: policy.safetensors, resume.safetensors, train.json, tb/."""
    env: Any
    """Its N training environments (one batched env)."""
    rng: np.random.Generator
    """Warm-up actions, SAC minibatches, VAE minibatches and draws."""
    gen: torch.Generator
    """Relabelling draws."""
    buffer: ReplayBuffer
    vae: ContextVAE | None
    offline: data.SituationData | None
    """The off-dynamics data (algorithms with offline_data)."""
    train_sequences: np.ndarray
    """Training-episode situation sequences kept for the VAE (M, T, dc)."""
    history: list[dict[str, float]] = field(default_factory=list)
    last_losses: dict[str, float] = field(default_factory=dict)


class Trainer:
    """S runs of one config that differ only in the seed, trained in lockstep; `run()` trains to
    `cfg.total_steps`, resumable from each run's `resume.safetensors`.

    `out_dir` is one folder (a solo run of `cfg.seed`, or of the one seed in `seeds`) or one folder per
    seed of `seeds`; `run()` returns the policy path in the same form (one path, or one per seed)."""

    def __init__(self, cfg: TrainConfig, out_dir: str | os.PathLike | Sequence[str | os.PathLike],
                 seeds: Sequence[int] | None = None, device: str | torch.device = "cpu"):
        self._solo = isinstance(out_dir, (str, os.PathLike))
        dirs = _folders(out_dir)
        seeds = [cfg.seed] if seeds is None else [int(s) for s in seeds]
        if len(seeds) != len(dirs) or len(set(seeds)) != len(seeds):
            raise ValueError(f"Trainer: distinct seeds, one folder each (got seeds {seeds}, {len(dirs)} folders)")
        self.spec = spec = get_spec(cfg.env, **cfg.env_kwargs)
        cfgs = seed_configs(cfg, seeds)
        self.cfg = cfgs[0]
        algo = cfg.algorithm
        vaes = [None] * len(cfgs)
        if algo.uses_vae:
            for c in cfgs:
                c.vae = c.vae or VAEConfig(situation_dim=spec.situation_dim)  # the paper's KL weight 1
            vaes = [ContextVAE(c.vae, seed=c.seed) for c in cfgs]
        self.input = AgentInput.for_spec(cfg.algo, spec, vaes[0].belief_dim if algo.uses_vae else 0)
        self.runs = [SeedRun(
            cfg=c, out=d, rng=np.random.default_rng(c.seed), gen=torch.Generator().manual_seed(c.seed), vae=vae,
            env=make_vec(c.env, num_envs=c.num_envs, z_set=c.z_set or algo.z_set, autoreset=False, **c.env_kwargs),
            buffer=ReplayBuffer(c.buffer_size, self.input.dim, spec.action_dim),
            offline=offline_sequences(c, spec) if algo.offline_data else None,
            train_sequences=np.zeros((0, spec.episode_length, spec.situation_dim)))
            for c, d, vae in zip(cfgs, dirs, vaes)]
        self.agent = SAC(self.input.dim, spec.action_dim, np.asarray(spec.action_low), np.asarray(spec.action_high),
                         self.cfg.sac, seeds=seeds, device=device)
        self.vae_trainer = VAETrainer([r.vae for r in self.runs]) if algo.uses_vae else None
        self.steps = 0
        """Environment steps of each seed so far (the seeds step together)."""
        self.episodes = 0
        self.updates_due = 0.0
        self.train_seconds = 0.0
        """Wall seconds spent in `run` so far, over every resumed segment (the resume files carry it)."""

    # -- VAE -----------------------------------------------------------------------------------
    def _vae_pool(self, r: SeedRun) -> np.ndarray:
        parts = [r.train_sequences]
        if r.offline is not None:
            parts.insert(0, r.offline.sequences)
        return np.concatenate([p for p in parts if len(p)], axis=0)

    def _pretrain_pool(self, r: SeedRun) -> np.ndarray:
        """The sequences a seed's VAE pretrains on (with its normaliser fitted to them): the offline test
        sequences, or without them the training environments' own."""
        if r.offline is not None:
            pool = r.offline.sequences
        else:  # context-aware generalization only: the training environments' own situation sequences
            pool = data.generate(r.cfg.env, r.cfg.z_set or r.cfg.algorithm.z_set, r.cfg.num_offline_per_z,
                                 self.spec.episode_length, seed=r.cfg.seed + 20_011, **r.cfg.env_kwargs).sequences
            r.train_sequences = pool
        r.vae.fit_normalizer(torch.tensor(pool, dtype=torch.float32))
        return pool

    def _pretrain_vae(self) -> None:
        pools = [self._pretrain_pool(r) for r in self.runs]
        if self.cfg.vae_pretrain_steps:
            self.vae_trainer.update_seeds(pools, self.cfg.vae_pretrain_steps, [r.rng for r in self.runs])

    # -- one episode round ------------------------------------------------------------------------
    def _agent_input(self, obs: dict, belief: np.ndarray | None, z: np.ndarray) -> np.ndarray:
        given = {"state": obs["state"], "situation": obs["situation"], "belief": belief, "z": z}
        return self.input.assemble({name: given[name] for name in self.input.part_names})

    def _episode(self, bar=None) -> list[float]:
        """One episode round of every seed's N environments; returns each seed's mean return."""
        cfg, spec, runs = self.cfg, self.spec, self.runs
        n, length = cfg.num_envs, spec.episode_length
        starts = [r.env.reset(seed=r.cfg.seed * 1_000_003 + self.episodes) for r in runs]
        obs = [o for o, _ in starts]
        trackers = [StreamingBelief(r.vae, n) if r.vae is not None else None for r in runs]
        test_beliefs = [full_sequence_beliefs(r.vae, r.offline.sequences) if cfg.algorithm.relabel else None
                        for r in runs]
        x = np.stack([self._agent_input(o, tr.update(o["situation"]) if tr else None, info["z"])
                      for o, tr, (_, info) in zip(obs, trackers, starts)])
        seq = np.empty((len(runs), n, length, spec.situation_dim))
        seq[:, :, 0] = [o["situation"] for o in obs]
        returns = np.zeros((len(runs), n))
        for t in range(length):
            if self.steps < cfg.learning_starts:
                action = np.stack([r.rng.uniform(spec.action_low, spec.action_high, size=(n, spec.action_dim))
                                   for r in runs])
            else:
                action = self.agent.act(x)
            if cfg.normalizer_warmup or self.steps >= cfg.learning_starts:
                self.agent.observe(x)
            x_next, ended = np.empty_like(x), []
            for i, (r, tracker) in enumerate(zip(runs, trackers)):
                next_obs, reward, terminated, truncated, info = r.env.step(action[i])
                done = terminated | truncated
                ended.append(bool(done.all()))
                if done.any() and not done.all():
                    raise RuntimeError(f"{cfg.env}: environments ended at different steps; the trainer needs "
                                       "fixed-length episodes")
                if done.all():
                    next_obs = info["final_obs"]
                next_belief = tracker.update(next_obs["situation"]) if tracker else None
                x_next[i] = self._agent_input(next_obs, next_belief, info.get("final_z", info["z"]))
                r.buffer.add(x[i], action[i], reward, x_next[i], terminated)
                if test_beliefs[i] is not None:
                    b_tilde, c_tilde = relabel(r.vae, test_beliefs[i], obs[i]["situation"], r.gen)
                    x_rel = self.input.replace(x[i], belief=b_tilde)
                    x_rel_next = self.input.replace(x_next[i], situation=c_tilde, belief=b_tilde)
                    r.buffer.add(x_rel, action[i], reward, x_rel_next, terminated)
                returns[i] += reward
                if t + 1 < length:
                    seq[i, :, t + 1] = next_obs["situation"]
                obs[i] = next_obs
            if any(ended) != all(ended):
                raise RuntimeError(f"{cfg.env}: the seeds' episodes ended at different steps")
            self.steps += n
            self._learn(n)
            if bar is not None:
                bar.update(n * len(runs))
            x = x_next
            if all(ended):
                break
        self.episodes += 1
        if self.vae_trainer is not None:
            for r, sq in zip(runs, seq):
                r.train_sequences = np.concatenate([r.train_sequences, sq], axis=0)[-cfg.max_vae_sequences:]
            if cfg.vae_updates_per_episode:
                self.vae_trainer.update_seeds([self._vae_pool(r) for r in runs], cfg.vae_updates_per_episode,
                                              [r.rng for r in runs])
        return [float(ret.mean()) for ret in returns]

    def _learn(self, new_steps: int) -> None:
        """The SAC updates due after `new_steps` environment steps of each seed, each on a minibatch per seed."""
        if self.steps < self.cfg.learning_starts:
            return
        self.updates_due += new_steps * self.cfg.updates_per_step
        buffers, rngs = [r.buffer for r in self.runs], [r.rng for r in self.runs]
        while self.updates_due >= 1.0:
            stats = self.agent.update(sample_seeds(buffers, self.cfg.sac.batch_size, rngs))
            for r, st in zip(self.runs, stats):
                r.last_losses = st
            self.updates_due -= 1.0

    # -- the run ----------------------------------------------------------------------------------
    def run(self, progress: bool = True, tensorboard: bool = True,
            stop_after_episodes: int | None = None) -> Path | list[Path]:
        """Train every seed to the budget; returns the policy checkpoint path(s). Per seed: history,
        TensorBoard run (out_dir/tb), checkpoints and train.json. `stop_after_episodes` ends early (as a
        kill would) after that many rounds in this call; a later `resume()` + `run()` continues."""
        from tqdm import tqdm

        started, spent = time.perf_counter(), self.train_seconds
        runs, cfg = self.runs, self.cfg
        for r in runs:
            r.out.mkdir(parents=True, exist_ok=True)
        writers = [_summary_writer(r.out / "tb") if tensorboard else None for r in runs]
        if self.vae_trainer is not None and self.episodes == 0:
            self._pretrain_vae()
        for r in runs:
            r.last_losses = {}
        seeds = ",".join(str(r.cfg.seed) for r in runs)
        bar = tqdm(total=cfg.total_steps * len(runs), initial=self.steps * len(runs), disable=not progress,
                   unit="step", desc=f"{cfg.algo} {cfg.env} seed{'s' if len(runs) > 1 else ''} {seeds}",
                   dynamic_ncols=True)
        t0, s0, done_here = time.perf_counter(), self.steps, 0
        while self.steps < cfg.total_steps:
            rets = self._episode(bar)
            sps = (self.steps - s0) / max(time.perf_counter() - t0, 1e-9)  # per seed
            for r, ret, writer in zip(runs, rets, writers):
                r.history.append({"step": self.steps, "episode": self.episodes, "return": ret, "sps": sps})
                if writer is not None:
                    writer.add_scalar("charts/episodic_return", ret, self.steps)
                    writer.add_scalar("charts/SPS", sps, self.steps)
                    for k, v in r.last_losses.items():
                        writer.add_scalar(k, v, self.steps)
            bar.set_postfix(ret="/".join(f"{x:.1f}" for x in rets), sps=f"{sps * len(runs):.0f}")
            done_here += 1
            finished = self.steps >= cfg.total_steps
            if finished or self.episodes % cfg.checkpoint_every_episodes == 0:
                self.train_seconds = spent + time.perf_counter() - started
                self.save_checkpoints()
            if stop_after_episodes is not None and done_here >= stop_after_episodes and not finished:
                break
        bar.close()
        self.train_seconds = spent + time.perf_counter() - started
        for r, writer in zip(runs, writers):
            if writer is not None:
                writer.close()
            (r.out / "train.json").write_text(json.dumps({"config": r.cfg.to_dict(), "history": r.history,
                                                          "train_seconds": self.train_seconds},
                                                         indent=1, default=str))
        paths = [r.out / "policy.safetensors" for r in runs]
        return paths[0] if self._solo else paths

    # -- checkpoints ------------------------------------------------------------------------------
    def policy_meta(self, i: int = 0) -> dict[str, Any]:
        """The policy file's description of seed index i's run."""
        s, cfg = self.spec, self.runs[i].cfg
        return {"env": cfg.env, "env_kwargs": cfg.env_kwargs, "algo": cfg.algo,
                "obs_layout": self.input.names, "state_names": s.state_names, "situation_names": s.situation_names,
                "action_names": s.action_names, "z_names": s.z_names, "action_low": s.action_low,
                "action_high": s.action_high, "episode_length": s.episode_length,
                "belief_dim": self.input.dim_of("belief"),
                "config": cfg.to_dict(), "steps": self.steps, "versions": checkpoint.package_versions()}

    def save_checkpoints(self) -> None:
        """Every seed's policy file (what deployment needs: the actor, not the critics or optimisers, and
        the VAE, with the layout) and resume file. The resume files are a set (the seeds resume at one
        step): all are written as NEXT_RESUME first, then renamed, so a kill at any moment leaves every seed
        a file at one common step (`checkpoint.consistent_resume_files`)."""
        sac = self.agent.state_dicts()
        vae = self.vae_trainer.state_dicts() if self.vae_trainer is not None else [None] * len(self.runs)
        for i, r in enumerate(self.runs):
            policy_file.save(r.out / "policy.safetensors", self.input, self.agent.deploy_state_dict(i),
                             r.vae.state_dict() if r.vae is not None else None, self.policy_meta(i))
        for i, r in enumerate(self.runs):
            groups = {"sac": sac[i], "buffer": {k: torch.as_tensor(v) for k, v in r.buffer.state_dict().items()},
                      "rng": {"relabel": r.gen.get_state()}}
            if vae[i] is not None:
                groups["vae"] = vae[i]
                groups["data"] = {"train_sequences": torch.as_tensor(r.train_sequences)}
            meta = {"config": r.cfg.to_dict(), "steps": self.steps, "episodes": self.episodes,
                    "updates_due": self.updates_due, "rng": r.rng.bit_generator.state, "history": r.history,
                    "train_seconds": self.train_seconds, "versions": checkpoint.package_versions()}
            checkpoint.save_resume(r.out / checkpoint.NEXT_RESUME, groups, meta)
        for r in self.runs:
            os.replace(r.out / checkpoint.NEXT_RESUME, r.out / "resume.safetensors")

    @classmethod
    def resume(cls, out_dir: str | os.PathLike | Sequence[str | os.PathLike],
               device: str | torch.device = "cpu") -> "Trainer":
        """Rebuild the runs in `out_dir` (one folder, or one per seed) from their resume files, made
        consistent first, exactly where they were saved."""
        dirs = _folders(out_dir)
        checkpoint.consistent_resume_files(dirs)
        paths = [d / "resume.safetensors" for d in dirs]
        loaded = [checkpoint.load_resume(p) for p in paths]
        cfgs = [TrainConfig.from_dict(meta["config"]) for _, meta in loaded]
        base = {k: v for k, v in cfgs[0].to_dict().items() if k != "seed"}
        for c, path in zip(cfgs, paths):
            if {k: v for k, v in c.to_dict().items() if k != "seed"} != base:
                raise checkpoint.CheckpointError(f"{path}: not the config of {paths[0]} (the runs of one resume "
                                                 "must differ in the seed only)")
        if len({(m["steps"], m["episodes"], m["updates_due"]) for _, m in loaded}) != 1:
            raise checkpoint.CheckpointError(f"the runs in {[str(d) for d in dirs]} are not at the same step")
        self = cls(cfgs[0], out_dir, seeds=[c.seed for c in cfgs], device=device)
        need = {"sac", "buffer", "rng"} | ({"vae", "data"} if self.vae_trainer is not None else set())
        for (groups, _), path in zip(loaded, paths):
            if need - set(groups):
                raise checkpoint.CheckpointError(f"{path}: resume file lacks {sorted(need - set(groups))}")
        self.agent.load_state_dicts([g["sac"] for g, _ in loaded])
        if self.vae_trainer is not None:
            self.vae_trainer.load_state_dicts([g["vae"] for g, _ in loaded])
        for r, (groups, meta) in zip(self.runs, loaded):
            r.buffer.load_state_dict({k: v.numpy() for k, v in groups["buffer"].items()})
            if r.vae is not None:
                r.train_sequences = groups["data"]["train_sequences"].numpy()
            r.gen.set_state(groups["rng"]["relabel"])
            r.rng.bit_generator.state = meta["rng"]
            r.history = meta["history"]
        meta = loaded[0][1]
        self.steps, self.episodes, self.updates_due = meta["steps"], meta["episodes"], meta["updates_due"]
        self.train_seconds = float(meta.get("train_seconds", 0.0))  # older resume files: from this segment on
        return self


def _summary_writer(path: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(path))


def train(cfg: TrainConfig, out_dir: str | os.PathLike | Sequence[str | os.PathLike],
          seeds: Sequence[int] | None = None, resume: bool = False, progress: bool = True, tensorboard: bool = True,
          device: str | torch.device = "cpu") -> Path | list[Path]:
    """Train the seeds of `cfg` (None: cfg.seed) as one run, each in its folder of `out_dir` (as `Trainer`
    takes them); with resume=True, continue from the runs' resume files where every one has one. Returns
    the policy checkpoint path(s), as `Trainer.run`."""
    dirs = _folders(out_dir)
    present = [(d / "resume.safetensors").exists() or (d / checkpoint.NEXT_RESUME).exists() for d in dirs]
    if resume and any(present) and not all(present):
        raise ValueError(f"resume: only some of {[str(d) for d in dirs]} have a resume file; resume those "
                         "runs alone, or start the others anew")
    if resume and all(present):
        trainer = Trainer.resume(out_dir, device)
        want = [cfg.seed] if seeds is None else [int(s) for s in seeds]
        if [r.cfg.seed for r in trainer.runs] != want:
            raise ValueError(f"resume: the runs in {[str(d) for d in dirs]} are seeds "
                             f"{[r.cfg.seed for r in trainer.runs]}, not {want}")
    else:
        trainer = Trainer(cfg, out_dir, seeds, device)
    return trainer.run(progress=progress, tensorboard=tensorboard)


def parse_seeds(text: str) -> list[int]:
    """'0-4' -> [0, 1, 2, 3, 4]; '0,2,5' and mixes ('0-2,7') too (non-negative, distinct)."""
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            lo, _, hi = part.strip().partition("-")
            seeds.extend(range(int(lo), int(hi) + 1) if hi else [int(lo)])
    except ValueError:
        raise ValueError(f"seeds {text!r}: expected a range like 0-4 or a list like 0,1,2") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds {text!r}: expected distinct non-negative seeds")
    return seeds


def budget_episodes(cfg: TrainConfig) -> int:
    """Episode rounds the budget buys (each round steps all environments for one episode)."""
    return math.ceil(cfg.total_steps / (cfg.num_envs * get_spec(cfg.env, **cfg.env_kwargs).episode_length))
