"""Hindsight differentiable policy optimisation under the belief (after Alvo, Russo & Kanoria, "Neural inventory
control in networks via hindsight differentiable policy optimization", 2023), for lost sales.

Why this learner: in a lost-sales system every cost is a piecewise-linear function of the orders once the demand
path is fixed, so a simulated demand path (the "hindsight" of an episode) gives the exact gradient of the
episode's cost with respect to the policy's parameters by backpropagation through the dynamics. That is a
low-variance gradient where SAC's critic and the rollout learner's labels are noisy estimates,
and it is what the field's strongest learned lost-sales policies use. The policy never sees the demand process:
the simulator's knowledge enters only through the costs it differentiates.

The policy is structured as the literature's best simple rule is (capped base-stock): the network gives a level
S and a cap r, and the order is min(max(S - position, 0), r), rounded to a unit (straight-through in training,
so the simulated stock stays integer and the censored observations are the deployed ones). Its input is what a
warehouse knows, in units of the estimated demand so that one network serves means from 4 to 20:

- L, p, h (state channels);
- the censored sales so far (`CensoredHistory`): the Kaplan-Meier estimate of the demand distribution
  (`inventory.kaplan_meier`, as the online rule uses) through its mean m, coefficient of variation and the
  number of uncensored periods, the share of stock-out periods, and for cyclic demand the mean sales of the
  coming period's phase and of the next L + 1 phases relative to all sales;
- optionally COGOL's belief b_t = q(z | c_1:t) (the context VAE streaming the same censored situations), so
  the row with the belief and the row without are the same learner.

S = m (L + 1) exp(o_1) and r = m exp(o_2) with o the network's two outputs (m: the prior demand before any
uncensored sale): scale-equivariant, and at o = 0 it is a plain order-up-to of the mean demand over the lead time.

Training: `episodes` batches of `envs` problems of the distribution, each a cold start of `episode_length`
periods, with truncated backpropagation every `window` periods (the gradient of a lost-sales cost reaches back
about L periods, the longest lead time is 10); Adam on the mean cost per period in units of the problem's mean
demand (so every problem weighs about the same). Resumable every `save_every` episodes; each episode's demand
comes from its own generator, so a resumed run is the run that would have been.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cogol_ros.envs.demand_families import MAX_CYCLE
from cogol_ros.envs.lost_sales import MAX_LEAD_TIME, capped_base_stock, read_state
from cogol_ros.envs.lost_sales_env import MAX_ORDER, draw
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.inventory.kaplan_meier import KaplanMeier
from cogol_ros.learn import checkpoint
from cogol_ros.learn.belief import StreamingBelief
from cogol_ros.learn.vae import ContextVAE

HISTORY_FEATURES = 10
"""The columns of `CensoredHistory.features` (without the belief)."""


@dataclass
class HindsightConfig:
    """One training run (every field saved in its checkpoint)."""

    problems: dict[str, Any] = field(default_factory=lambda: ProblemDistribution().to_dict())
    belief: bool = True
    """Feed COGOL's belief (the context VAE over censored sales, `learn.censored_belief`)."""
    belief_settings: dict[str, Any] = field(default_factory=dict)
    """`RolloutPIConfig` fields of that belief (its `BELIEF_FIELDS` but problems and seed, which are this
    config's), so a run shares the rollout learner's trained belief."""
    episodes: int = 240
    envs: int = 256
    episode_length: int = 1000
    window: int = 50
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 3e-3
    """Adam's step size, decayed by a cosine to 5% of it over the episodes."""
    prior_demand: float = 12.0
    """The demand scale before any uncensored sale (the online protocol's prior, as the online rule's)."""
    support: int = 256
    """Demand values the Kaplan-Meier estimate keeps (larger sales count at the top)."""
    max_order: int = MAX_ORDER
    max_lead_time: int = 10
    save_every: int = 20
    seed: int = 0

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        ProblemDistribution.of(self.problems)
        for name in ("episodes", "envs", "episode_length", "window", "save_every", "max_order"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"HindsightConfig.{name} must be >= 1, got {getattr(self, name)}")
        from cogol_ros.learn.censored_belief import BELIEF_FIELDS

        extra = set(self.belief_settings) - (set(BELIEF_FIELDS) - {"problems", "seed"})
        if extra:
            raise ValueError(f"HindsightConfig.belief_settings: not belief fields: {sorted(extra)}")
        if not (self.lr > 0 and self.prior_demand > 0 and self.support >= 2):
            raise ValueError("HindsightConfig: lr and prior_demand must be > 0, support >= 2")


    def belief_config(self):
        """The settings of the censored-sales belief this run feeds."""
        from cogol_ros.learn.censored_belief import CensoredBeliefConfig

        return CensoredBeliefConfig(problems=self.problems, seed=self.seed, **self.belief_settings)


class CensoredHistory:
    """Running statistics of N streams' censored sales (each situation c = sales, stock-out, cycle, position)."""

    def __init__(self, n: int, support: int, prior_demand: float):
        self.n, self.support, self.prior = int(n), int(support), float(prior_demand)
        self.reset()

    def reset(self, idx=None) -> None:
        """Forget streams `idx` (all by default); their next situation is a cold start's empty one."""
        if idx is None:
            self.km = KaplanMeier(self.n, self.support)
            self.phase_sum = np.zeros((self.n, MAX_CYCLE))
            self.phase_count = np.zeros((self.n, MAX_CYCLE))
            self.stockouts = np.zeros(self.n)
            self.started = np.zeros(self.n, dtype=bool)
            return
        idx = np.asarray(idx)
        for arr in (self.km.events, self.km.censored, self.phase_sum, self.phase_count):
            arr[idx] = 0
        self.stockouts[idx] = 0
        self.started[idx] = False

    def observe(self, situation: np.ndarray) -> None:
        """Count c_t (n, 4) of every started stream; the first situation after a reset (no period played) is not an
        observation."""
        c = np.asarray(situation, dtype=np.float64)
        if c.shape != (self.n, 4) or not np.all(np.isfinite(c)) or np.any(c[:, 0] < 0):
            raise ValueError(f"censored history: situations must be ({self.n}, 4) finite with sales >= 0, "
                             f"got {c.shape}")
        rows = np.flatnonzero(self.started)
        if rows.size:
            sales, flag = np.rint(c[rows, 0]).astype(np.int64), c[rows, 1] > 0.5
            self.km.add(sales, flag, rows)
            cycle = np.maximum(c[rows, 2].astype(np.int64), 1)
            phase = (c[rows, 3].astype(np.int64) - 1) % cycle  # the period just played
            self.phase_sum[rows, phase] += sales
            self.phase_count[rows, phase] += 1
            self.stockouts[rows] += flag
        self.started[:] = True

    def features(self, situation: np.ndarray, lead_time: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(features (n, HISTORY_FEATURES), demand scale m (n,)) after `observe`."""
        c = np.asarray(situation, dtype=np.float64)
        events = self.km.num_events
        km = self.km.head()  # the columns that can hold mass: the same moments, a fraction of the cost
        pmf = km.pmf()
        v = np.arange(km.support, dtype=np.float64)
        km_mean = pmf @ v
        km_sd = np.sqrt(np.maximum(pmf @ v ** 2 - km_mean ** 2, 0.0))
        known = events > 0
        m = np.where(known, np.maximum(km_mean, 0.5), self.prior)
        cv = np.where(known, km_sd / m, 0.0)
        periods = self.phase_count.sum(-1)
        pooled = self.phase_sum.sum(-1) / np.maximum(periods, 1)
        phase_mean = np.where(self.phase_count > 0, self.phase_sum / np.maximum(self.phase_count, 1), pooled[:, None])
        rel = np.where(pooled[:, None] > 0, phase_mean / np.maximum(pooled[:, None], 1e-9), 1.0)
        cycle = np.maximum(c[:, 2].astype(np.int64), 1)
        now = c[:, 3].astype(np.int64) % cycle
        rows = np.arange(self.n)
        lead = np.asarray(lead_time, dtype=np.int64)
        ahead = np.stack([rel[rows, (now + j) % cycle] for j in range(MAX_LEAD_TIME + 1)], axis=1)
        within = np.arange(MAX_LEAD_TIME + 1)[None, :] <= lead[:, None]
        rel_lead = (ahead * within).sum(-1) / within.sum(-1)
        feats = np.column_stack([
            np.log(m / 10.0), np.minimum(cv, 5.0), np.log1p(events) / 8.0, self.stockouts / np.maximum(periods, 1),
            np.log1p(periods) / 8.0, known, rel[rows, now] - 1.0, rel_lead - 1.0, cycle > 1, (cycle - 1) / 6.0])
        return feats, m


def policy_inputs(history_feats: np.ndarray, state: np.ndarray, belief: np.ndarray | None) -> np.ndarray:
    """The network's input: L/10, log p, log h from the state's last three channels, the history's features and
    the belief (if any)."""
    s = np.asarray(state, dtype=np.float64)
    parts = [s[:, -3:-2] / 10.0, np.log(s[:, -2:-1]) / 3.0, np.log(s[:, -1:]), history_feats]
    if belief is not None:
        parts.append(np.asarray(belief, dtype=np.float64))
    return np.concatenate(parts, axis=1).astype(np.float32)


def tanh_mlp(in_dim: int, hidden: tuple[int, ...], start: tuple[float, ...]) -> nn.Sequential:
    """Tanh layers, then a linear head with zero weights and the bias `start`: every hindsight network's outputs start
    at the rule they are a correction of, whatever the inputs."""
    layers, d = [], in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.Tanh()]
        d = h
    last = nn.Linear(d, len(start))
    nn.init.zeros_(last.weight)
    with torch.no_grad():
        last.bias.copy_(torch.tensor(start, dtype=torch.float32))
    return nn.Sequential(*layers, last)


class LevelCapNet(nn.Module):
    """(o_1, o_2) from the inputs; the last layer starts at an order-up-to of the mean lead-time demand + 10%, the
    cap at 1.5 means."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = tanh_mlp(in_dim, hidden, (math.log(1.1), math.log(1.5)))

    def forward(self, x):
        return self.net(x)


def level_cap(out: torch.Tensor, scale: torch.Tensor, lead_time: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    o = out.clamp(-3.0, 3.0)
    return scale * (lead_time + 1.0) * torch.exp(o[:, 0]), scale * torch.exp(o[:, 1])


def order_of(level: torch.Tensor, cap: torch.Tensor, position: torch.Tensor, max_order: int) -> torch.Tensor:
    """min(max(S - position, 0), r, max_order), rounded to a unit with the gradient of the unrounded order."""
    q = torch.minimum(torch.clamp(level - position, min=0.0), cap).clamp(max=float(max_order))
    return q + (torch.round(q) - q).detach()


class TorchPlant:
    """`envs.lost_sales.LostSalesBatch`'s dynamics in torch, differentiable in the orders (same timing: arrival,
    order on the position, demand, cost on the end-of-period on hand)."""

    def __init__(self, lead_time: np.ndarray, penalty: np.ndarray, holding: np.ndarray, max_lead_time: int):
        n = len(lead_time)
        self.lead = torch.as_tensor(np.asarray(lead_time), dtype=torch.long)
        self.penalty = torch.as_tensor(np.asarray(penalty), dtype=torch.float32)
        self.holding = torch.as_tensor(np.asarray(holding), dtype=torch.float32)
        width = max(max_lead_time, 1)
        self.now = (self.lead == 0).float()
        self.slot = torch.zeros(n, width)
        later = self.lead > 0
        self.slot[torch.arange(n)[later], self.lead[later] - 1] = 1.0
        self.onhand = torch.zeros(n)
        self.pipeline = torch.zeros(n, width)

    def detach(self) -> None:
        self.onhand, self.pipeline = self.onhand.detach(), self.pipeline.detach()

    @property
    def position(self) -> torch.Tensor:
        return self.onhand + self.pipeline.sum(-1)

    def state(self) -> np.ndarray:
        """`LostSalesBatch.features()`: on hand, the pipeline's first max_lead_time - 1 slots, L, p, h."""
        width = self.pipeline.shape[1]
        cols = [self.onhand.detach()[:, None], self.pipeline.detach()[:, :max(width - 1, 0)],
                self.lead[:, None].float(), self.penalty[:, None], self.holding[:, None]]
        return torch.cat(cols, dim=1).numpy().astype(np.float64)

    def step(self, order: torch.Tensor, demand: torch.Tensor):
        """Returns (cost, sales, stockout) of the period."""
        onhand = self.onhand + order * self.now
        self.pipeline = self.pipeline + order[:, None] * self.slot
        sales = torch.minimum(onhand, demand)
        onhand = onhand - sales
        cost = self.holding * onhand + self.penalty * (demand - sales)
        stockout = onhand.detach() < 0.5
        self.onhand = onhand + self.pipeline[:, 0]
        self.pipeline = torch.cat([self.pipeline[:, 1:], torch.zeros_like(self.pipeline[:, :1])], dim=1)
        return cost, sales.detach(), stockout


class HindsightPolicy:
    """The deployable learner: its history statistics, belief streams and capped base-stock orders
    (`evaluate.Acting`). It keeps its own memory of the censored sales (as a rule does): stepped once per period,
    reset per episode, so the policy node runs it as it runs a rule file, on (state, situation)."""

    algo = "hindsight"

    def __init__(self, net: LevelCapNet, vae: ContextVAE | None, cfg: HindsightConfig, num_streams: int = 1):
        from cogol_ros.envs.lost_sales_env import make_spec
        from cogol_ros.inventory.agent_meta import situational_input

        self.net, self.vae, self.cfg, self.num_streams = net.eval(), vae, cfg, num_streams
        self.history = CensoredHistory(num_streams, cfg.support, cfg.prior_demand)
        self.beliefs = StreamingBelief(vae.eval(), num_streams) if vae is not None else None
        self.env_kwargs = {"observation": "censored", "max_order": int(cfg.max_order),
                           "max_lead_time": int(cfg.max_lead_time)}
        self.spec = make_spec(**self.env_kwargs)
        self.safe_action = self.spec.safe_action()
        self.input = situational_input(self.spec)
        """(s, c): the belief, where it has one, is its own (streamed from c inside), not a topic."""

    @property
    def meta(self) -> dict[str, Any]:
        """What a policy file's header says of a Policy: env, names, bounds; and the learner's settings."""
        from cogol_ros.inventory.agent_meta import spec_meta

        return {"algo": self.algo + ("" if self.vae is not None else "-no-belief"),
                **spec_meta(self.spec, self.env_kwargs), "belief": self.vae is not None}

    def with_streams(self, n: int) -> "HindsightPolicy":
        return HindsightPolicy(self.net, self.vae, self.cfg, n)

    def reset(self, idx=None) -> None:
        self.history.reset(idx)
        if self.beliefs is not None:
            self.beliefs.reset(idx)

    def update_belief(self, situation) -> np.ndarray:
        """Take in c_t (n, 4) without acting: the censored-sales statistics and the belief streams move on (what an
        offline sales history gives before deployment, `reproduce.lost_sales_offline`); returns the belief (n, 0
        without one)."""
        c = np.atleast_2d(np.asarray(situation, dtype=np.float64))
        self.history.observe(c)
        return self.beliefs.update(c) if self.beliefs is not None else np.zeros((len(c), 0))

    def parameters(self, state, situation) -> tuple[np.ndarray, np.ndarray]:
        """(S, r) of each stream this period, after taking in its situation."""
        s = np.asarray(state, dtype=np.float64)
        b = self.update_belief(situation)
        belief = b if self.beliefs is not None else None
        lead = read_state(s).lead_time.astype(np.float64)
        feats, m = self.history.features(situation, lead)
        with torch.inference_mode():
            out = self.net(torch.from_numpy(policy_inputs(feats, s, belief)))
            level, cap = level_cap(out, torch.as_tensor(m, dtype=torch.float32),
                                   torch.as_tensor(lead, dtype=torch.float32))
        return level.numpy().astype(np.float64), cap.numpy().astype(np.float64)

    def step(self, state, situation, z=None) -> np.ndarray:
        """The orders (n, 1) of every stream's period, after taking in its situation (one stream's (dim,) vectors,
        as the policy node passes them, count as (1, dim))."""
        s = np.atleast_2d(np.asarray(state, dtype=np.float64))
        situation = np.atleast_2d(np.asarray(situation, dtype=np.float64))
        if s.shape != (self.num_streams, self.spec.state_dim) or not np.all(np.isfinite(s)):
            raise ValueError(f"hindsight policy: state must be finite ({self.num_streams}, {self.spec.state_dim}), "
                             f"got {s.shape}")
        level, cap = self.parameters(s, situation)
        q = capped_base_stock(level, read_state(s).position, cap)
        return np.rint(np.clip(q, 0.0, self.cfg.max_order))[:, None]

    def save(self, path: Path) -> None:
        tensors = {f"net.{k}": v for k, v in self.net.state_dict().items()}
        if self.vae is not None:
            tensors.update({f"vae.{k}": v for k, v in self.vae.state_dict().items()})
        checkpoint.save(path, tensors, {"algo": self.algo, "config": asdict(self.cfg),
                                        "in_dim": self.net.net[0].in_features}, kind="hindsight-policy")

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1) -> "HindsightPolicy":
        from cogol_ros.learn.censored_belief import SITUATION_DIM
        from cogol_ros.learn.vae import VAEConfig

        tensors, meta = checkpoint.load(path, kind="hindsight-policy")
        cfg = HindsightConfig(**meta["config"])
        net = LevelCapNet(int(meta["in_dim"]), cfg.hidden)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        vae = None
        if cfg.belief:
            rcfg = cfg.belief_config()
            vae = ContextVAE(VAEConfig(situation_dim=SITUATION_DIM, **rcfg.vae), seed=cfg.seed)
            vae.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("vae.")})
        return cls(net, vae, cfg, num_streams)


def the_belief(cfg: HindsightConfig, folder: Path, shared: Path | None) -> ContextVAE | None:
    """COGOL's censored-sales belief (`learn.censored_belief.belief`: trained once, reused from
    `shared` when it holds one of the same settings), or None without one."""
    if not cfg.belief:
        return None
    from cogol_ros.learn.censored_belief import belief

    path = shared if shared is not None else folder / "belief.safetensors"
    return belief(cfg.belief_config(), path)


def run_episode(net: LevelCapNet, vae: ContextVAE | None, cfg: HindsightConfig, rng: np.random.Generator,
                opt: torch.optim.Optimizer | None = None) -> float:
    """One batch of `envs` cold starts of `episode_length` periods; with `opt`, a gradient step every `window`
    periods. Returns the mean cost per period in units of mean demand."""
    problems = ProblemDistribution.of(cfg.problems)
    drawn = problems.sample(cfg.envs, rng)
    z = drawn["z"]
    plant = TorchPlant(drawn["lead_time"], drawn["penalty"], drawn["holding"], cfg.max_lead_time)
    cycle = z[:, 2].astype(np.int64)
    means = z[:, 3:3 + MAX_CYCLE]
    norm = torch.as_tensor(np.array([means[i, :cycle[i]].mean() for i in range(cfg.envs)]), dtype=torch.float32)
    history = CensoredHistory(cfg.envs, cfg.support, cfg.prior_demand)
    beliefs = StreamingBelief(vae, cfg.envs) if vae is not None else None
    lead = torch.as_tensor(drawn["lead_time"], dtype=torch.float32)
    c = np.column_stack([np.zeros(cfg.envs), np.ones(cfg.envs), cycle, np.zeros(cfg.envs)])
    known = np.column_stack([drawn["lead_time"], drawn["penalty"], drawn["holding"]]).astype(np.float64)
    # the state channels the network reads (L, p, h: `policy_inputs` takes the last three), fixed per episode
    total, losses = 0.0, []
    for t0 in range(0, cfg.episode_length, cfg.window):
        plant.detach()
        chunk = []
        for t in range(t0, min(t0 + cfg.window, cfg.episode_length)):
            history.observe(c)
            b = beliefs.update(c) if beliefs is not None else None
            feats, m = history.features(c, drawn["lead_time"])
            x = torch.from_numpy(policy_inputs(feats, known, b))
            level, cap = level_cap(net(x), torch.as_tensor(m, dtype=torch.float32), lead)
            q = order_of(level, cap, plant.position, cfg.max_order)
            d = torch.as_tensor(draw(z, np.full(cfg.envs, t), rng), dtype=torch.float32)
            cost, sales, stockout = plant.step(q, d)
            chunk.append(cost / norm)
            c = np.column_stack([sales.numpy(), stockout.numpy(), cycle, (t + 1) % cycle]).astype(np.float64)
        losses.append(window_step(chunk, net, opt))
        total += len(chunk)
    return float(sum(losses) / total)


def window_step(chunk: list[torch.Tensor], net: nn.Module, opt: torch.optim.Optimizer | None) -> float:
    """One window of truncated backpropagation through the plant: the mean of its per-period costs, a clipped
    gradient step with `opt` (none without), and the window's summed cost (for the episode's mean)."""
    loss = torch.stack(chunk).mean()
    if opt is not None:
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
    return float(loss.detach()) * len(chunk)


def cosine_lr(lr: float, episode: int, episodes: int) -> float:
    """Adam's step size at `episode`: a cosine from lr down to 5% of it over the episodes."""
    return lr * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * episode / episodes)))


def finished_run(out: Path, want: dict[str, Any], episodes: int) -> Path | None:
    """The policy of a finished run of this config in `out` (its train.json says so), else None."""
    done, policy_path = out / "train.json", out / "policy.safetensors"
    if done.exists() and policy_path.exists():
        saved = json.loads(done.read_text())
        if saved["config"] == want and len(saved["history"]) >= episodes:
            return policy_path
    return None


def train_run(cfg, out_dir: str | Path, build, episode, save, resume_kind: str, label: str,
              progress: bool = True) -> Path:
    """One resumable training run of a hindsight learner whose config has episodes, lr, save_every and seed: a
    finished run of the same config in out_dir returns at once; else torch is seeded, `build()` makes the network,
    Adam with a cosine learning rate runs `episode(net, opt, rng)` per batch (`train_episodes`), and `save(net, path)`
    writes out_dir/policy.safetensors beside train.json (the config and the cost per batch). Returns the policy path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    want = json.loads(json.dumps(asdict(cfg), default=list))
    finished = finished_run(out, want, cfg.episodes)
    if finished is not None:
        return finished
    torch.manual_seed(cfg.seed)
    net = build()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    history = train_episodes(out, want, net, opt, cfg.episodes, cfg.save_every, cfg.seed,
                             lambda ep: cosine_lr(cfg.lr, ep, cfg.episodes), lambda rng: episode(net, opt, rng),
                             resume_kind, label, progress)
    save(net, out / "policy.safetensors")
    (out / "train.json").write_text(json.dumps({"config": want, "history": history}, separators=(",", ":")))
    return out / "policy.safetensors"


def train_episodes(out: Path, want: dict[str, Any], net: nn.Module, opt: torch.optim.Optimizer, episodes: int,
                   save_every: int, seed: int, lr_at, episode, resume_kind: str, label: str,
                   progress: bool = True) -> list[dict[str, float]]:
    """The resumable loop both hindsight learners share: resume from out/resume.safetensors (when its config is
    `want`), run `episode(rng)` (one batch with a gradient step, returning its cost) for the missing episodes with
    each episode's own generator and learning rate `lr_at(ep)`, and save the resume file every `save_every`
    episodes. Returns the cost history."""
    resume_path = out / "resume.safetensors"
    history: list[dict[str, float]] = []
    if resume_path.exists():
        groups, meta = checkpoint.load_groups(resume_path, kind=resume_kind)
        if meta["config"] == want:
            net.load_state_dict(groups["net"])
            opt.load_state_dict(_unflatten_opt(groups["opt"], meta["opt_meta"]))
            history = meta["history"]
    t_start = time.perf_counter()
    for ep in range(len(history), episodes):
        for g in opt.param_groups:
            g["lr"] = lr_at(ep)
        cost = episode(np.random.default_rng([seed, ep]))
        history.append({"episode": ep, "cost_per_mean_demand": cost, "seconds": time.perf_counter() - t_start})
        if progress:
            print(f"{label} ep {ep + 1}/{episodes}: cost {cost:.4f} per unit of mean demand "
                  f"({time.perf_counter() - t_start:.0f} s)", flush=True)
        if (ep + 1) % save_every == 0 or ep + 1 == episodes:
            tensors, opt_meta = _flatten_opt(opt.state_dict())
            checkpoint.save_groups(resume_path, {"net": net.state_dict(), "opt": tensors},
                                   {"config": want, "opt_meta": opt_meta, "history": history}, kind=resume_kind)
    return history


def train_hindsight(cfg: HindsightConfig, out_dir: str | Path, shared_belief: Path | None = None,
                    progress: bool = True) -> Path:
    """Train into out_dir (resuming its resume file; a finished run with the same config returns at once);
    writes policy.safetensors and train.json (the cost per episode). Returns the policy path."""
    parts: dict[str, Any] = {}

    def build() -> LevelCapNet:  # the belief first (trained once, or read), then the network, as seeded
        parts["vae"] = vae = the_belief(cfg, Path(out_dir), shared_belief)
        return LevelCapNet(3 + HISTORY_FEATURES + (vae.belief_dim if vae is not None else 0), cfg.hidden)

    return train_run(cfg, out_dir, build, lambda net, opt, rng: run_episode(net, parts["vae"], cfg, rng, opt),
                     lambda net, path: HindsightPolicy(net, parts["vae"], cfg).save(path), "hindsight-resume",
                     "hindsight", progress)


def _flatten_opt(state: dict) -> tuple[dict[str, torch.Tensor], dict]:
    """Adam's state as tensors plus JSON (safetensors holds tensors only)."""
    tensors, meta = {}, {"param_groups": state["param_groups"], "state": {}}
    for pid, st in state["state"].items():
        meta["state"][str(pid)] = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}_{k}"] = v.reshape(-1) if v.dim() == 0 else v
                meta["state"][str(pid)][k] = {"tensor": f"{pid}_{k}", "scalar": v.dim() == 0}
            else:
                meta["state"][str(pid)][k] = {"value": v}
    return tensors, meta


def _unflatten_opt(tensors: dict[str, torch.Tensor], meta: dict) -> dict:
    state = {}
    for pid, st in meta["state"].items():
        state[int(pid)] = {k: (tensors[v["tensor"]].reshape(()) if v["scalar"] else tensors[v["tensor"]])
                           if "tensor" in v else v["value"] for k, v in st.items()}
    return {"state": state, "param_groups": meta["param_groups"]}
