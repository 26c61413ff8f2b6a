"""Rollout policy improvement under the belief (after Temizoz et al., "Deep Controlled Learning", EJOR 2025).

Model-free deep RL rarely beats capped base-stock on lost sales; approximate policy iteration with simulated
rollouts does. This learner keeps COGOL's belief (the context VAE streaming q(z | sales so far)) and replaces
SAC by classification of improved actions:

1. the belief: the library's censored-sales belief (`cogol_ros.learn.censored_belief`: a `ContextVAE` trained on
   censored sales sequences of the training distribution), the same encoder COGOL streams;
2. iteration i: run the current policy (iteration 0: a capped base-stock teacher that knows the simulated
   demand, since the simulator does) on `envs` problems of the distribution from a cold start, and snapshot
   `states_per_iteration` states at random periods (plant, situation, belief state, problem);
3. for each snapshot every candidate order (a window of `window` orders around the current policy's) is scored by
   `rollouts` simulated futures of `horizon` periods under the current policy, with common random numbers (the
   same demand paths for every candidate of a state); the label is a distribution over the candidates,
   softmin of their mean costs at the temperature of the state's own rollout noise (`labels`: "soft"), or the
   cheapest candidate alone ("argmin", DCL's);
4. the network (an MLP over state, situation and belief with a categorical head over orders 0..max_order)
   is trained by cross-entropy on the labels of this and earlier iterations; it is the next policy.

Why soft labels: with 8 rollouts of 40 periods the candidates' mean costs differ by less than their noise, so
the cheapest of 21 is close to a uniform draw from the window (the argmin run's cross-entropy stayed at 2.3-2.5
nats, about log 11), and the network trained on those labels ordered so far off that it cost 52.9 per period
against its teacher's 24.9. A softmin at the noise's own scale keeps what the rollouts know (which candidates
are plausibly best) and averages the noise out over similar states.

The network never sees z: the simulator's knowledge enters only through labels (what a rollout found best).
Everything is batched numpy/torch over snapshots x candidates x rollouts. `RolloutPolicy` is the deployable
side: numpy in, numpy out, with N belief streams, the `evaluate.Acting` interface.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cogol_ros.envs.lost_sales import LostSalesBatch, capped_base_stock
from cogol_ros.envs.lost_sales_env import draw, recording_levels
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.learn import checkpoint
from cogol_ros.learn.censored_belief import SITUATION_DIM, CensoredBeliefConfig, belief
from cogol_ros.learn.belief import StreamingBelief
from cogol_ros.learn.vae import ContextVAE, VAEConfig

LABELS = ("soft", "argmin")
"""How rollout costs become a state's label (`RolloutPIConfig.labels`)."""

@dataclass
class RolloutPIConfig:
    """One training run of the rollout learner (every field saved in its checkpoint)."""

    problems: dict[str, Any] = field(default_factory=lambda: ProblemDistribution().to_dict())
    max_order: int = 60
    max_lead_time: int = 10
    iterations: int = 5
    envs: int = 256
    """Problems simulated at once when collecting states."""
    episode_length: int = 500
    """Periods of a collection episode (a cold start each); snapshots at uniform random periods of it."""
    states_per_iteration: int = 12_800
    chunk: int = 128
    """Snapshots scored per batched rollout."""
    window: int = 21
    """Candidate orders per state: the current policy's order +- window // 2 (clipped to 0..max_order)."""
    rollouts: int = 8
    horizon: int = 40
    hidden: tuple[int, ...] = (128, 128)
    """The order network's MLP (the rollouts' CPU is mostly its forward passes: 128 wide costs a third of 256)."""
    epochs: int = 40
    """Cross-entropy epochs per iteration (8 epochs of 512, 200 steps, left iteration 1's network far worse
    than the teacher it imitated: its own rollouts gained 335 per state, the teacher's 5.5)."""
    batch_size: int = 256
    lr: float = 1e-3
    keep_iterations: int = 2
    """Labels of this many latest iterations train the network."""
    labels: str = "soft"
    """soft: softmin of the candidates' mean costs at the temperature of their standard error (module docstring);
    argmin: the cheapest candidate (one-hot)."""
    vae: dict[str, Any] = field(default_factory=lambda: {"decoder_target": "level", "latent_dim": 2})
    vae_sequences: int = 512
    vae_length: int = 500
    vae_steps: int = 1500
    teacher_cap_sd: float = 1.0
    """Iteration 0's teacher: CBS at the recorder's level, capped at mean + this many sds of a period's demand."""
    seed: int = 0

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        ProblemDistribution.of(self.problems)
        for name in ("iterations", "envs", "episode_length", "states_per_iteration", "chunk", "window", "rollouts",
                     "horizon", "epochs", "batch_size", "keep_iterations", "vae_sequences", "vae_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"RolloutPIConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.vae_length < 2:
            raise ValueError("RolloutPIConfig.vae_length must be >= 2")
        if self.labels not in LABELS:
            raise ValueError(f"RolloutPIConfig.labels must be one of {', '.join(LABELS)}, got {self.labels!r}")


def features(state: np.ndarray, situation: np.ndarray, belief: np.ndarray) -> np.ndarray:
    """The network's input: stock and sales scaled by 1/20 (the largest mean of the distribution), L/10, log p,
    h, the situation's flags, and the belief (mean, variance) as the VAE gives it."""
    s = np.asarray(state, dtype=np.float64)
    c = np.asarray(situation, dtype=np.float64)
    stock = s[:, :-3] / 20.0
    position = stock.sum(-1, keepdims=True)
    params = np.column_stack([s[:, -3] / 10.0, np.log(s[:, -2]), s[:, -1]])
    sit = np.column_stack([c[:, 0] / 20.0, c[:, 1], c[:, 2] / 7.0, c[:, 3] / 7.0])
    return np.concatenate([stock, position, params, sit, np.asarray(belief, dtype=np.float64)], axis=1
                          ).astype(np.float32)


class OrderNet(nn.Module):
    """Logits over orders 0..max_order from `features`."""

    def __init__(self, in_dim: int, max_order: int, hidden: tuple[int, ...]):
        super().__init__()
        layers, d = [], in_dim
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ReLU()]
            d = h
        layers.append(nn.Linear(d, max_order + 1))
        self.net = nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class Streams:
    """N lost-sales systems, each with its problem, situation and belief state: what collection and rollouts
    step (a snapshot is a row selection of it, `take`)."""

    def __init__(self, z, lead_time, penalty, holding, max_lead_time: int, vae: ContextVAE):
        n = len(z)
        self.z = np.asarray(z, dtype=np.float64)
        self.plant = LostSalesBatch(n, lead_time, penalty, holding, max_lead_time)
        self.t = np.zeros(n, dtype=np.int64)
        self.c = np.column_stack([np.zeros(n), np.ones(n), self.z[:, 2], np.zeros(n)])
        self.vae = vae
        self.hidden = vae.initial_hidden(n)
        self.belief = np.zeros((n, vae.belief_dim))
        self.sales_sum = np.zeros(n)
        """Units sold since the start (a running statistic of the censored history, for `lab/scripts/rollout_check.py`)."""

    @property
    def n(self) -> int:
        return len(self.z)

    def state(self) -> np.ndarray:
        return self.plant.features()

    @torch.inference_mode()
    def observe(self) -> None:
        """Feed c_t to the belief (before the decision of period t)."""
        mean, logvar, self.hidden = self.vae.step(torch.as_tensor(self.c, dtype=torch.float32), self.hidden)
        self.belief = self.vae.belief_vector(mean, logvar).numpy().astype(np.float64)

    def step(self, orders: np.ndarray, demand: np.ndarray) -> np.ndarray:
        """Place `orders`, meet `demand`; returns the period's cost and sets c_{t+1}."""
        out = self.plant.step(orders.astype(np.int64), demand.astype(np.int64))
        self.t = self.t + 1
        self.sales_sum = self.sales_sum + out.sales
        cyc = self.z[:, 2]
        self.c = np.column_stack([out.sales, out.stockout, cyc, self.t % cyc]).astype(np.float64)
        return out.cost

    def take(self, rows: np.ndarray, repeat: int = 1) -> "Streams":
        """A copy of rows `rows`, each repeated `repeat` times (row-major: row 0's copies first)."""
        rows = np.repeat(np.asarray(rows), repeat)
        new = object.__new__(Streams)
        new.z, new.t, new.c = self.z[rows].copy(), self.t[rows].copy(), self.c[rows].copy()
        new.sales_sum = self.sales_sum[rows].copy()
        p = self.plant
        new.plant = LostSalesBatch(len(rows), p.lead_time[rows], p.penalty[rows], p.holding[rows], p.max_lead_time)
        new.plant.onhand, new.plant.pipeline = p.onhand[rows].copy(), p.pipeline[rows].copy()
        new.vae, new.hidden, new.belief = self.vae, self.hidden[torch.as_tensor(rows)].clone(), self.belief[rows].copy()
        return new


class Teacher:
    """Iteration 0's policy: capped base-stock at the recorder's newsvendor level, capped at a period's mean plus
    `cap_sd` sds, from the simulated problem's true demand (a simulator's rule, never deployed)."""

    def __init__(self, cap_sd: float):
        self.cap_sd = cap_sd

    def parameters(self, st: Streams) -> tuple[np.ndarray, np.ndarray]:
        """(order-up-to level, cap) of each stream this period."""
        p = st.plant
        level = recording_levels(st.z, p.lead_time, p.penalty, p.holding)
        cycle = st.z[:, 2].astype(np.int64)
        m = st.z[np.arange(st.n), 3 + st.t % cycle]
        fam = st.z[:, 0].astype(np.int64)
        var = np.select([fam == 0, fam == 1], [m, m * (m + 1.0)], m + m * m / np.maximum(st.z[:, 1], 1e-9))
        return level.astype(np.float64), np.rint(m + self.cap_sd * np.sqrt(var))

    def orders(self, st: Streams) -> np.ndarray:
        level, cap = self.parameters(st)
        return capped_base_stock(level, st.plant.position, cap).astype(np.int64)


class NetPolicy:
    """The network's greedy order on `Streams` (the belief already fed with c_t)."""

    def __init__(self, net: OrderNet, max_order: int):
        self.net, self.max_order = net, max_order

    @torch.inference_mode()
    def logits(self, st: Streams) -> torch.Tensor:
        return self.net(torch.from_numpy(features(st.state(), st.c, st.belief)))

    def orders(self, st: Streams) -> np.ndarray:
        return self.logits(st).argmax(-1).numpy().astype(np.int64)


def _demand_paths(z: np.ndarray, t0: np.ndarray, rollouts: int, horizon: int, rng) -> np.ndarray:
    """(S, K, H) demand of each snapshot's problem from its period t0 on: the common random numbers of its
    candidates."""
    zs = np.repeat(z, rollouts, axis=0)
    t = np.repeat(t0, rollouts)
    return np.stack([draw(zs, t + h, rng) for h in range(horizon)], axis=1).reshape(len(z), rollouts, horizon)


def score_candidates(snap: Streams, policy, cfg: RolloutPIConfig, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(candidates (S, W), mean rollout cost (S, W), its standard error (S,)) of each snapshot (its belief fed with
    c_t): candidate w is ordered now, then `policy` acts for the rest of the horizon, on the same K demand paths
    for every w. The standard error is that of a candidate's cost relative to the candidates' mean, over the K
    paths (common random numbers cancel what all candidates share)."""
    s, w, k, h = snap.n, cfg.window, cfg.rollouts, cfg.horizon
    centre = policy.orders(snap)
    cand = np.clip(centre[:, None] + np.arange(w)[None, :] - w // 2, 0, cfg.max_order)
    cand = np.sort(cand, axis=1)
    demand = _demand_paths(snap.z, snap.t, k, h, rng)  # (S, K, H)
    run = snap.take(np.arange(s), w * k)  # rows: state, then candidate, then rollout
    d = np.broadcast_to(demand[:, None], (s, w, k, h)).reshape(s * w * k, h)
    cost = run.step(np.repeat(cand.ravel(), k), d[:, 0])
    for t in range(1, h):
        run.observe()
        cost = cost + run.step(policy.orders(run), d[:, t])
    per_path = cost.reshape(s, w, k)
    rel = per_path - per_path.mean(1, keepdims=True)
    se = rel.std(-1, ddof=1).mean(-1) / np.sqrt(k) if k > 1 else np.zeros(s)
    return cand, per_path.mean(-1), se


def labels(cand: np.ndarray, cost: np.ndarray, se: np.ndarray, max_order: int, kind: str = "soft") -> np.ndarray:
    """(S, max_order + 1) target distributions over orders from the candidates' mean costs: softmin at temperature
    se (floored at 1e-6 of the cost scale), or one-hot on the cheapest. Duplicate candidates (clipped at 0 or
    max_order) count once."""
    s = len(cand)
    out = np.zeros((s, max_order + 1))
    if kind == "argmin":
        out[np.arange(s), cand[np.arange(s), cost.argmin(1)]] = 1.0
        return out
    tau = np.maximum(se, 1e-6 * np.maximum(np.abs(cost).mean(1), 1.0))[:, None]
    w = np.exp(-(cost - cost.min(1, keepdims=True)) / tau)
    first = np.ones_like(cand, dtype=bool)
    first[:, 1:] = cand[:, 1:] != cand[:, :-1]  # sorted: a repeat follows its first
    np.add.at(out, (np.repeat(np.arange(s), cand.shape[1]), cand.ravel()), (w * first).ravel())
    return out / out.sum(1, keepdims=True)


def collect(policy, cfg: RolloutPIConfig, vae: ContextVAE, rng: np.random.Generator) -> Streams:
    """`states_per_iteration` snapshots of the policy's cold-start episodes on fresh problems, each at a uniform
    random period, its belief fed with that period's c_t; `.collect_cost` is the policy's mean cost per period
    over those episodes (its score on the training distribution)."""
    problems = ProblemDistribution.of(cfg.problems)
    parts = []
    need = cfg.states_per_iteration
    cost, passes = 0.0, 0
    while need > 0:
        passes += 1
        drawn = problems.sample(cfg.envs, rng)
        st = Streams(drawn["z"], drawn["lead_time"], drawn["penalty"], drawn["holding"], cfg.max_lead_time, vae)
        per_env = max(1, -(-need // cfg.envs))
        at = np.sort(rng.integers(0, cfg.episode_length, size=(cfg.envs, per_env)), axis=1)
        for t in range(cfg.episode_length):
            st.observe()
            rows, hits = np.nonzero(at == t)
            if rows.size:
                parts.append(st.take(rows))
            cost = cost + st.step(policy.orders(st), draw(st.z, st.t, rng))
        need -= cfg.envs * per_env
    snaps = _slice(_concat(parts), slice(0, cfg.states_per_iteration))
    snaps.collect_cost = float(cost.mean() / (cfg.episode_length * passes))
    return snaps


def _concat(parts: list[Streams]) -> Streams:
    new = object.__new__(Streams)
    new.z = np.concatenate([p.z for p in parts])
    new.t = np.concatenate([p.t for p in parts])
    new.c = np.concatenate([p.c for p in parts])
    new.sales_sum = np.concatenate([p.sales_sum for p in parts])
    pl = [p.plant for p in parts]
    new.plant = LostSalesBatch(len(new.z), np.concatenate([p.lead_time for p in pl]),
                               np.concatenate([p.penalty for p in pl]), np.concatenate([p.holding for p in pl]),
                               pl[0].max_lead_time)
    new.plant.onhand = np.concatenate([p.onhand for p in pl])
    new.plant.pipeline = np.concatenate([p.pipeline for p in pl])
    new.vae, new.hidden = parts[0].vae, torch.cat([p.hidden for p in parts])
    new.belief = np.concatenate([p.belief for p in parts])
    return new


def _slice(st: Streams, sl: slice) -> Streams:
    return st.take(np.arange(st.n)[sl])


def fit(net: OrderNet, x: np.ndarray, y: np.ndarray, cfg: RolloutPIConfig, gen: torch.Generator) -> float:
    """Cross-entropy epochs on (features, target distribution over orders); returns the last epoch's mean loss."""
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y.astype(np.float32))
    loss_sum = 0.0
    for _ in range(cfg.epochs):
        perm = torch.randperm(len(xt), generator=gen)
        loss_sum, batches = 0.0, 0
        for i in range(0, len(xt), cfg.batch_size):
            idx = perm[i:i + cfg.batch_size]
            loss = nn.functional.cross_entropy(net(xt[idx]), yt[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum, batches = loss_sum + float(loss.detach()), batches + 1
        loss_sum /= max(batches, 1)
    return loss_sum


def train_rollout_pi(cfg: RolloutPIConfig, out_dir: str | Path, progress: bool = True) -> Path:
    """The whole run into out_dir: policy.safetensors (network + VAE + config) after every iteration and
    train.json (per-iteration labels' improvement, loss, wall time); a run resumes at its last iteration."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path, log_path = out / "policy.safetensors", out / "train.json"
    rng = np.random.default_rng([cfg.seed, 1])
    gen = torch.Generator().manual_seed(cfg.seed)
    history: list[dict[str, Any]] = []
    data: list[tuple[np.ndarray, np.ndarray]] = []
    in_dim = features(np.ones((1, cfg.max_lead_time + 3)), np.ones((1, SITUATION_DIM)),
                      np.ones((1, 2 * VAEConfig(situation_dim=SITUATION_DIM, **cfg.vae).latent_dim))).shape[1]
    if path.exists() and log_path.exists():
        saved = json.loads(log_path.read_text())
        if saved["config"] != json.loads(json.dumps(asdict(cfg), default=list)):
            raise ValueError(f"{out}: a run of another config is there; use another folder")
        pol = RolloutPolicy.load(path)
        vae, net, history = pol.vae, pol.net, saved["history"]
        rng.bit_generator.state = saved["rng"]
        gen.set_state(torch.tensor(saved["gen"], dtype=torch.uint8))
        with np.load(out / "labels.npz") as f:
            data = [(f[f"x{i}"], f[f"y{i}"]) for i in range(len(f.files) // 2)]
    else:
        t0 = time.perf_counter()
        vae = belief(CensoredBeliefConfig.of(cfg), out / "belief.safetensors")
        net = OrderNet(in_dim, cfg.max_order, cfg.hidden)
        history.append({"iteration": -1, "what": "belief", "wall_seconds": time.perf_counter() - t0})
    while sum(h["iteration"] >= 0 for h in history) < cfg.iterations:
        it = sum(h["iteration"] >= 0 for h in history)
        t0 = time.perf_counter()
        policy = Teacher(cfg.teacher_cap_sd) if it == 0 else NetPolicy(net, cfg.max_order)
        snaps = collect(policy, cfg, vae, rng)
        xs, ys, gains = [], [], []
        for i in range(0, snaps.n, cfg.chunk):
            part = _slice(snaps, slice(i, i + cfg.chunk))
            cand, cost, se = score_candidates(part, policy, cfg, rng)
            here = cost[np.arange(part.n), np.argmax(cand == policy.orders(part)[:, None], axis=1)]
            gains.append(here - cost.min(1))
            xs.append(features(part.state(), part.c, part.belief))
            ys.append(labels(cand, cost, se, cfg.max_order, cfg.labels).astype(np.float32))
        data = (data + [(np.concatenate(xs), np.concatenate(ys))])[-cfg.keep_iterations:]
        loss = fit(net, np.concatenate([d[0] for d in data]), np.concatenate([d[1] for d in data]), cfg, gen)
        history.append({"iteration": it, "states": int(snaps.n), "loss": loss,
                        "collect_cost_per_period": snaps.collect_cost,
                        "rollout_gain_per_state": float(np.concatenate(gains).mean()),
                        "wall_seconds": time.perf_counter() - t0})
        np.savez_compressed(out / "labels.npz", **{f"{k}{i}": v for i, d in enumerate(data) for k, v in zip("xy", d)})
        RolloutPolicy(net, vae, cfg).save(path)
        log_path.write_text(json.dumps({"config": asdict(cfg), "history": history, "rng": rng.bit_generator.state,
                                        "gen": gen.get_state().tolist()}, indent=1, default=list))
        if progress:
            print(f"rollout-pi iteration {it}: {history[-1]}", flush=True)
    return path


class RolloutPolicy:
    """The deployable rollout learner: its belief streams and greedy orders (`evaluate.Acting`)."""

    algo = "rollout-pi"

    def __init__(self, net: OrderNet, vae: ContextVAE, cfg: RolloutPIConfig, num_streams: int = 1):
        self.net, self.vae, self.cfg, self.num_streams = net.eval(), vae.eval(), cfg, num_streams
        self.beliefs = StreamingBelief(self.vae, num_streams)

    def with_streams(self, n: int) -> "RolloutPolicy":
        return RolloutPolicy(self.net, self.vae, self.cfg, n)

    def reset(self, idx=None) -> None:
        self.beliefs.reset(idx)

    @torch.inference_mode()
    def step(self, state, situation, z=None) -> np.ndarray:
        belief = self.beliefs.update(situation)
        logits = self.net(torch.from_numpy(features(state, situation, belief)))
        return logits.argmax(-1).numpy().astype(np.float64)[:, None]

    def save(self, path: Path) -> None:
        tensors = {f"net.{k}": v for k, v in self.net.state_dict().items()}
        tensors.update({f"vae.{k}": v for k, v in self.vae.state_dict().items()})
        checkpoint.save(path, tensors, {"algo": self.algo, "config": asdict(self.cfg),
                                        "in_dim": self.net.net[0].in_features}, kind="rollout-policy")

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1) -> "RolloutPolicy":
        tensors, meta = checkpoint.load(path, kind="rollout-policy")
        cfg = RolloutPIConfig(**meta["config"])
        net = OrderNet(int(meta["in_dim"]), cfg.max_order, cfg.hidden)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        vae = ContextVAE(VAEConfig(situation_dim=SITUATION_DIM, **cfg.vae), seed=cfg.seed)
        vae.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("vae.")})
        return cls(net, vae, cfg, num_streams)
