"""The COGOL trainer and its variants under one loop and one budget.

| algo              | agent input  | VAE trained on                              | relabelled tuples |
|-------------------|--------------|---------------------------------------------|-------------------|
| `cogol`           | (s, c, b)    | offline test sequences + training episodes  | yes (Algorithm 1) |
| `cogol-no-offdyn` | (s, c, b)    | training-environment sequences only         | no                |
| `situational`     | (s, c)       | -                                           | no                |
| `oracle`          | (s, c, z)    | - (acts in the *test* environments, sees z) | no                |

The loop reads top to bottom: reset N training environments at each episode boundary (a seed per
episode, so that a resumed run replays exactly), stream the belief, act, step, store the tuple (and its
relabelled copy), update SAC, and at episode ends train the VAE further and write checkpoints.
Episodes of every environment here have a fixed length and never terminate early, so the N
environments end together; the loop relies on it and says so if it is not the case.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cogol_ros import checkpoint, data
from cogol_ros.belief import StreamingBelief
from cogol_ros.envs import get_spec, make_vec
from cogol_ros.offdyn import full_sequence_beliefs, relabel
from cogol_ros.policy import deploy_keys
from cogol_ros.replay import ReplayBuffer
from cogol_ros.sac import SAC, SACConfig
from cogol_ros.vae import ContextVAE, VAEConfig, VAETrainer

ALGOS = ("cogol", "cogol-no-offdyn", "situational", "oracle")


@dataclass
class TrainConfig:
    """One training run. Every field is saved in the checkpoint."""

    env: str = "tracking"
    """Short environment name (tracking, cheetah-goal, inventory)."""
    algo: str = "cogol"
    """One of ALGOS."""
    total_steps: int = 40_000
    """Environment steps, summed over the parallel environments (the budget shared by all variants)."""
    num_envs: int = 8
    """Training environments stepped as one batch."""
    seed: int = 0
    learning_starts: int = 2_000
    """Environment steps of uniform random actions before SAC updates begin."""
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
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algo {self.algo!r}; choose one of {', '.join(ALGOS)}")
        for name, low in (("total_steps", 1), ("num_envs", 1), ("learning_starts", 0), ("buffer_size", 1),
                          ("checkpoint_every_episodes", 1), ("vae_pretrain_steps", 0), ("vae_updates_per_episode", 0),
                          ("num_offline_per_z", 1)):
            if getattr(self, name) < low:
                raise ValueError(f"{name} must be >= {low}, got {getattr(self, name)}")
        if self.updates_per_step < 0:
            raise ValueError(f"updates_per_step must be >= 0, got {self.updates_per_step}")
        if self.offline_situations and self.algo != "cogol":
            raise ValueError(f"offline situations are used by cogol only (off-dynamics learning); {self.algo} "
                             "would ignore them")
        if isinstance(self.sac, dict):
            self.sac = SACConfig(**self.sac)
        if isinstance(self.vae, dict):
            self.vae = VAEConfig(**self.vae)

    @property
    def uses_belief(self) -> bool:
        return self.algo in ("cogol", "cogol-no-offdyn")

    @property
    def off_dynamics(self) -> bool:
        return self.algo == "cogol"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "TrainConfig":
        return cls(**d)


def obs_layout(spec, algo: str, belief_dim: int) -> list[str]:
    """Names of the agent's flat input vector, in order: state, situation, then belief or z."""
    names = [f"s.{n}" for n in spec.state_names] + [f"c.{n}" for n in spec.situation_names]
    if algo in ("cogol", "cogol-no-offdyn"):
        half = belief_dim // 2
        names += [f"b.mean{i}" for i in range(half)] + [f"b.var{i}" for i in range(half)]
    elif algo == "oracle":
        names += [f"z.{n}" for n in spec.z_names]
    return names


def offline_sequences(cfg: TrainConfig, spec) -> data.SituationData:
    """The off-dynamics data: the user's file, or sequences generated from the test z set."""
    if cfg.offline_situations:
        d = data.load(cfg.offline_situations, expected_channels=spec.situation_names, env=cfg.env)
    else:
        d = data.generate(cfg.env, "test", cfg.num_offline_per_z, spec.episode_length, seed=cfg.seed + 10_007,
                          **cfg.env_kwargs)
    return d


class Trainer:
    """State of one run; `run()` trains to `cfg.total_steps`, resumable from `out_dir/resume.safetensors`."""

    def __init__(self, cfg: TrainConfig, out_dir: str | Path):
        self.cfg = cfg
        self.out = Path(out_dir)
        self.spec = get_spec(cfg.env, **cfg.env_kwargs)
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        z_set = "test" if cfg.algo == "oracle" else "train"
        self.env = make_vec(cfg.env, num_envs=cfg.num_envs, z_set=z_set, autoreset=False, **cfg.env_kwargs)
        self.vae = self.vae_trainer = None
        belief_dim = 0
        if cfg.uses_belief:
            vcfg = cfg.vae or VAEConfig(situation_dim=self.spec.situation_dim, kl_weight=0.3)
            cfg.vae = vcfg
            self.vae = ContextVAE(vcfg, seed=cfg.seed)
            self.vae_trainer = VAETrainer(self.vae)
            belief_dim = self.vae.belief_dim
        self.layout = obs_layout(self.spec, cfg.algo, belief_dim)
        self.agent = SAC(len(self.layout), self.spec.action_dim, np.asarray(self.spec.action_low),
                         np.asarray(self.spec.action_high), cfg.sac, seed=cfg.seed)
        self.buffer = ReplayBuffer(cfg.buffer_size, len(self.layout), self.spec.action_dim)
        self.offline = offline_sequences(cfg, self.spec) if cfg.off_dynamics else None
        self.train_sequences = np.zeros((0, self.spec.episode_length, self.spec.situation_dim))
        self.steps = 0
        self.episodes = 0
        self.updates_due = 0.0
        self.history: list[dict[str, float]] = []

    # -- VAE -----------------------------------------------------------------------------------
    def _vae_pool(self) -> np.ndarray:
        parts = [self.train_sequences]
        if self.offline is not None:
            parts.insert(0, self.offline.sequences)
        return np.concatenate([p for p in parts if len(p)], axis=0)

    def _pretrain_vae(self) -> None:
        if self.offline is not None:
            pool = self.offline.sequences
        else:  # context-aware generalization only: the training environments' own situation sequences
            pool = data.generate(self.cfg.env, "train", self.cfg.num_offline_per_z, self.spec.episode_length,
                                 seed=self.cfg.seed + 20_011, **self.cfg.env_kwargs).sequences
            self.train_sequences = pool
        self.vae.fit_normalizer(torch.tensor(pool, dtype=torch.float32))
        if self.cfg.vae_pretrain_steps:
            self.vae_trainer.update(pool, self.cfg.vae_pretrain_steps, self.rng)

    # -- one episode round ------------------------------------------------------------------------
    def _agent_input(self, obs: dict, belief: np.ndarray | None, z: np.ndarray) -> np.ndarray:
        parts = [obs["state"], obs["situation"]]
        if belief is not None:
            parts.append(belief)
        elif self.cfg.algo == "oracle":
            parts.append(z)
        return np.concatenate(parts, axis=1)

    def _episode(self, bar=None) -> float:
        cfg, env = self.cfg, self.env
        n = cfg.num_envs
        obs, info = env.reset(seed=cfg.seed * 1_000_003 + self.episodes)
        tracker = StreamingBelief(self.vae, n) if self.vae is not None else None
        belief = tracker.update(obs["situation"]) if tracker else None
        test_beliefs = full_sequence_beliefs(self.vae, self.offline.sequences) if cfg.off_dynamics else None
        seq = np.empty((n, self.spec.episode_length, self.spec.situation_dim))
        seq[:, 0] = obs["situation"]
        x = self._agent_input(obs, belief, info["z"])
        returns = np.zeros(n)
        for t in range(self.spec.episode_length):
            if self.steps < cfg.learning_starts:
                action = self.rng.uniform(self.spec.action_low, self.spec.action_high, size=(n, self.spec.action_dim))
            else:
                action = self.agent.act(x)
            self.agent.observe(x)
            next_obs, reward, terminated, truncated, info = env.step(action)
            done = terminated | truncated
            if done.any() and not done.all():
                raise RuntimeError(f"{cfg.env}: environments ended at different steps; the trainer needs "
                                   "fixed-length episodes")
            if done.all():
                next_obs = info["final_obs"]
            next_belief = tracker.update(next_obs["situation"]) if tracker else None
            x_next = self._agent_input(next_obs, next_belief, info.get("final_z", info["z"]))
            self.buffer.add(x, action, reward, x_next, terminated)
            if test_beliefs is not None:
                b_tilde, c_tilde = relabel(self.vae, test_beliefs, obs["situation"], self.gen)
                ds, dc = self.spec.state_dim, self.spec.situation_dim
                x_rel = np.concatenate([x[:, :ds + dc], b_tilde], axis=1)
                x_rel_next = np.concatenate([next_obs["state"], c_tilde, b_tilde], axis=1)
                self.buffer.add(x_rel, action, reward, x_rel_next, terminated)
            returns += reward
            self.steps += n
            if t + 1 < self.spec.episode_length:
                seq[:, t + 1] = next_obs["situation"]
            self._learn(n)
            if bar is not None:
                bar.update(n)
            obs, belief, x = next_obs, next_belief, x_next
            if done.all():
                break
        self.episodes += 1
        if self.vae is not None:
            self.train_sequences = np.concatenate([self.train_sequences, seq], axis=0)[-cfg.max_vae_sequences:]
            if cfg.vae_updates_per_episode:
                self.vae_trainer.update(self._vae_pool(), cfg.vae_updates_per_episode, self.rng)
        return float(returns.mean())

    def _learn(self, new_steps: int) -> None:
        if self.steps < self.cfg.learning_starts:
            return
        self.updates_due += new_steps * self.cfg.updates_per_step
        while self.updates_due >= 1.0:
            self.last_losses = self.agent.update(self.buffer.sample(self.cfg.sac.batch_size, self.rng))
            self.updates_due -= 1.0

    # -- the run ----------------------------------------------------------------------------------
    def run(self, progress: bool = True, tensorboard: bool = True, stop_after_episodes: int | None = None) -> Path:
        """Train to the budget; returns the policy checkpoint path. `stop_after_episodes` ends early
        (as a kill would) after that many rounds in this call; a later `resume()` + `run()` continues."""
        from tqdm import tqdm

        self.out.mkdir(parents=True, exist_ok=True)
        writer = _summary_writer(self.out / "tb") if tensorboard else None
        if self.vae is not None and self.episodes == 0:
            self._pretrain_vae()
        self.last_losses: dict[str, float] = {}
        bar = tqdm(total=self.cfg.total_steps, initial=self.steps, disable=not progress, unit="step",
                   desc=f"{self.cfg.algo} {self.cfg.env}", dynamic_ncols=True)
        t0, s0, done_here = time.perf_counter(), self.steps, 0
        while self.steps < self.cfg.total_steps:
            ret = self._episode(bar)
            sps = (self.steps - s0) / max(time.perf_counter() - t0, 1e-9)
            self.history.append({"step": self.steps, "episode": self.episodes, "return": ret, "sps": sps})
            bar.set_postfix(ret=f"{ret:.1f}", sps=f"{sps:.0f}")
            if writer is not None:
                writer.add_scalar("charts/episodic_return", ret, self.steps)
                writer.add_scalar("charts/SPS", sps, self.steps)
                for k, v in self.last_losses.items():
                    writer.add_scalar(k, v, self.steps)
            done_here += 1
            finished = self.steps >= self.cfg.total_steps
            if finished or self.episodes % self.cfg.checkpoint_every_episodes == 0:
                self.save_policy(self.out / "policy.safetensors")
                self.save_resume(self.out / "resume.safetensors")
            if stop_after_episodes is not None and done_here >= stop_after_episodes and not finished:
                break
        bar.close()
        if writer is not None:
            writer.close()
        (self.out / "train.json").write_text(json.dumps({"config": self.cfg.to_dict(), "history": self.history},
                                                        indent=1, default=str))
        return self.out / "policy.safetensors"

    # -- checkpoints ------------------------------------------------------------------------------
    def policy_meta(self) -> dict[str, Any]:
        s = self.spec
        return {"env": self.cfg.env, "env_kwargs": self.cfg.env_kwargs, "algo": self.cfg.algo,
                "obs_layout": self.layout, "state_names": s.state_names, "situation_names": s.situation_names,
                "action_names": s.action_names, "z_names": s.z_names, "action_low": s.action_low,
                "action_high": s.action_high, "episode_length": s.episode_length,
                "belief_dim": self.vae.belief_dim if self.vae is not None else 0,
                "config": self.cfg.to_dict(), "steps": self.steps, "versions": checkpoint.package_versions()}

    def save_policy(self, path: Path) -> None:
        tensors = {f"sac.{k}": v for k, v in deploy_state(self.agent).items()}
        if self.vae is not None:
            tensors.update({f"vae.{k}": v for k, v in self.vae.state_dict().items()})
        checkpoint.save(path, tensors, self.policy_meta(), kind="policy")

    def save_resume(self, path: Path) -> None:
        tensors = {f"sac.{k}": v for k, v in self.agent.state_dict().items()}
        tensors.update({f"buffer.{k}": torch.as_tensor(v) for k, v in self.buffer.state_dict().items()})
        if self.vae is not None:
            tensors.update({f"vae.{k}": v for k, v in vae_trainer_state(self.vae_trainer).items()})
            tensors["train_sequences"] = torch.as_tensor(self.train_sequences)
        tensors["torch_rng"] = torch.get_rng_state()
        tensors["torch_gen"] = self.gen.get_state()
        meta = {"config": self.cfg.to_dict(), "steps": self.steps, "episodes": self.episodes,
                "updates_due": self.updates_due, "rng": self.rng.bit_generator.state, "history": self.history,
                "versions": checkpoint.package_versions()}
        checkpoint.save(path, tensors, meta, kind="resume")

    @classmethod
    def resume(cls, out_dir: str | Path) -> "Trainer":
        """Rebuild a run from `out_dir/resume.safetensors`, exactly where it was saved."""
        path = Path(out_dir) / "resume.safetensors"
        tensors, meta = checkpoint.load(path, kind="resume")
        self = cls(TrainConfig.from_dict(meta["config"]), out_dir)
        self.agent.load_state_dict(_prefixed(tensors, "sac."))
        self.buffer.load_state_dict({k: v.numpy() for k, v in _prefixed(tensors, "buffer.").items()})
        if self.vae is not None:
            load_vae_trainer_state(self.vae_trainer, _prefixed(tensors, "vae."))
            self.train_sequences = tensors["train_sequences"].numpy()
        torch.set_rng_state(tensors["torch_rng"])
        self.gen.set_state(tensors["torch_gen"])
        self.rng.bit_generator.state = meta["rng"]
        self.steps, self.episodes, self.updates_due = meta["steps"], meta["episodes"], meta["updates_due"]
        self.history = meta["history"]
        return self


def deploy_state(agent: SAC) -> dict[str, torch.Tensor]:
    """What acting needs of an agent: networks, normaliser, bounds; not the optimiser or generators."""
    state = agent.state_dict()
    return {k: state[k] for k in deploy_keys(state)}


def vae_trainer_state(vt: VAETrainer) -> dict[str, torch.Tensor]:
    """The VAE's weights and buffers plus its Adam moments, as flat tensors (for resume)."""
    d = {f"model.{k}": v for k, v in vt.model.state_dict().items()}
    for name, p in vt.model.named_parameters():
        st = vt.optimizer.state.get(p, {})
        d[f"optim.{name}.step"] = torch.as_tensor(st.get("step", torch.zeros(())), dtype=torch.float32)
        d[f"optim.{name}.exp_avg"] = st.get("exp_avg", torch.zeros_like(p))
        d[f"optim.{name}.exp_avg_sq"] = st.get("exp_avg_sq", torch.zeros_like(p))
    d["num_updates"] = torch.tensor(vt.num_updates)
    return {k: v.detach().clone().contiguous() for k, v in d.items()}


def load_vae_trainer_state(vt: VAETrainer, d: dict[str, torch.Tensor]) -> None:
    vt.model.load_state_dict(_prefixed(d, "model."))
    names = [n for n, _ in vt.model.named_parameters()]
    state = {i: {"step": d[f"optim.{n}.step"].clone(), "exp_avg": d[f"optim.{n}.exp_avg"].clone(),
                 "exp_avg_sq": d[f"optim.{n}.exp_avg_sq"].clone()} for i, n in enumerate(names)}
    vt.optimizer.load_state_dict({"state": state, "param_groups": vt.optimizer.state_dict()["param_groups"]})
    vt.num_updates = int(d["num_updates"])


def _prefixed(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}


def _summary_writer(path: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(str(path))


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = False, progress: bool = True,
          tensorboard: bool = True) -> Path:
    """Train (or continue a killed run with resume=True) and return the policy checkpoint path."""
    if resume and (Path(out_dir) / "resume.safetensors").exists():
        trainer = Trainer.resume(out_dir)
    else:
        trainer = Trainer(cfg, out_dir)
    return trainer.run(progress=progress, tensorboard=tensorboard)


def budget_episodes(cfg: TrainConfig) -> int:
    """Episode rounds the budget buys (each round steps all environments for one episode)."""
    return math.ceil(cfg.total_steps / (cfg.num_envs * get_spec(cfg.env, **cfg.env_kwargs).episode_length))
