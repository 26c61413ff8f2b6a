"""The hindsight (differentiable-plant) learner on the seasonal warehouse's own plant: k SKUs, lost sales, demand
seen in full, orders counted in the SKU's own units.

Why: the paper's learner (SAC on (s, c, b)) earns 92% of a two-parameter EWMA rule there. Demand is exogenous, so
a batch of demand paths is an exact simulator of any policy on them, and the plant (`envs.inventory`: arrival,
sales = min(stock, demand), the order entering the pipeline) is differentiable in the orders: the profit of a whole
episode is backpropagated into the policy, as in `scaled_hindsight` for lost sales.

The policy is a residual on the EWMA order-up-to rule a practitioner deploys: target = (L + 1) f exp(o), f the
exponentially weighted mean demand through today (weight `BASE_ALPHA`), o the network's output, its last layer
starting at o = log(theta0): the rule itself. Every input is unitless (ratios of the SKU's own averages, the
calendar, L, log((price - unit cost + goodwill) / holding)), so one network serves any scale; an optional belief
(COGOL's `StreamingBelief` over the situations) is appended to the inputs (`belief` of the config).

Training draws demand as the env does (`SeasonFamily`: the seasonal log-AR(1) process with its level, amplitude,
period, autocorrelation and noise drawn over ranges that cover the env's training and test patterns), with level
shifts and promotion days, lead times and economics drawn too; costs are counted per unit of the path's level.
"""
from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from cogol_ros.config_json import from_json, to_json
from cogol_ros.envs.inventory import (DAYS_PER_YEAR, EPISODE_LENGTH, InventoryConfig, MAX_ORDER, calendar_day,
                                      inventory_position, make_spec)
from cogol_ros.inventory.hindsight_po import tanh_mlp, train_run, window_step
from cogol_ros.learn import checkpoint

CALENDAR_PERIODS = (7, 14, 28, 91, 182, 364)
"""Periods (days dividing the 364-day year) whose phase of tomorrow is an input: a season of the calendar."""
ALPHAS = (0.05, 0.15, 0.4, 0.8)
"""Smoothing weights of the demand averages the network reads."""
REFERENCE = 1
"""The average every other is divided by (ALPHAS[REFERENCE])."""
BASE_ALPHA = 0.4
"""The forecast the target is a multiple of (an EWMA rule's, at the fast end of practice)."""
ERROR_ALPHA = 0.1
"""Smoothing of the mean absolute one-step error of the base forecast."""
WARM_DAYS = 50
TINY = 1e-9
IN_DIM = 4 + 1 + 2 * len(CALENDAR_PERIODS) + 1 + 3
"""log ratios (3 averages and today's demand), the error, the calendar, days seen, and L / 30, 1 / (L + 1), log(p / h)."""
LEAD_LIMIT = 30
DEFAULT_SIZES = {"num_skus": 1, "lead_time": 2, "max_order": MAX_ORDER}
"""The seasonal env's defaults of the sizes an agent's file records."""


@dataclass(frozen=True)
class SeasonFamily:
    """The demand paths and economics drawn per training episode (frozen: part of a run's config)."""

    level_range: tuple[float, float] = (0.5, 5000.0)
    """Log-uniform; the plant and the inputs are scale-free, so this only guards the arithmetic."""
    amplitude_range: tuple[float, float] = (0.0, 0.9)
    periods: tuple[int, ...] = CALENDAR_PERIODS
    rho_range: tuple[float, float] = (0.0, 0.9)
    noise_range: tuple[float, float] = (0.02, 0.5)
    shift_probability: float = 0.2
    shift_range: tuple[float, float] = (0.5, 2.0)
    """A level shift's factor, log-uniform, at a uniform day of the middle 60% of the episode."""
    promo_rate: float = 0.005
    """Per day, the chance of a promotion (2-4 x demand that day)."""
    lead_times: tuple[int, int] = (1, 14)
    unit_cost_range: tuple[float, float] = (0.3, 0.8)
    goodwill_range: tuple[float, float] = (0.0, 0.5)
    holding_range: tuple[float, float] = (0.01, 0.2)
    """Per unit and day, log-uniform; price is 1."""
    env_probability: float = 0.5
    """The share of paths at the env's own economics (price 1, unit cost 0.6, holding 0.05, goodwill 0.2, L = 2)."""

    def to_dict(self) -> dict[str, Any]:
        return to_json(self)

    @classmethod
    def of(cls, value: "SeasonFamily | dict[str, Any]") -> "SeasonFamily":
        return from_json(cls, value)

    def sample(self, n: int, length: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """n paths: demand (n, T), calendar day of day 0 (n,), level (n,), lead time, economics, initial stock."""
        level = np.exp(rng.uniform(*np.log(self.level_range), n))
        amp = rng.uniform(*self.amplitude_range, n)
        period = rng.choice(np.asarray(self.periods), n)
        rho = rng.uniform(*self.rho_range, n)
        noise = rng.uniform(*self.noise_range, n)
        day0 = rng.integers(DAYS_PER_YEAR, size=n)
        v = noise ** 2 / (1 - rho ** 2)
        x = np.sqrt(v) * rng.standard_normal(n)
        t = np.arange(length)
        days = (day0[:, None] + t[None, :]) % DAYS_PER_YEAR
        mean = level[:, None] * (1 + amp[:, None] * np.sin(2 * np.pi * days / period[:, None]))
        xs = np.empty((n, length))
        for j in range(length):
            xs[:, j] = x
            x = rho * x + noise * rng.standard_normal(n)
        demand = mean * np.exp(xs - v[:, None] / 2)
        shift = rng.random(n) < self.shift_probability
        at = rng.integers(int(0.2 * length), max(int(0.8 * length), int(0.2 * length) + 1), n)
        factor = np.exp(rng.uniform(*np.log(self.shift_range), n))
        demand *= np.where(shift[:, None] & (t[None, :] >= at[:, None]), factor[:, None], 1.0)
        promo = rng.random((n, length)) < self.promo_rate
        demand *= np.where(promo, rng.uniform(2.0, 4.0, (n, length)), 1.0)
        env = rng.random(n) < self.env_probability
        cfg = InventoryConfig()
        lead = np.where(env, 2, rng.integers(self.lead_times[0], self.lead_times[1] + 1, n))
        unit = np.where(env, cfg.unit_cost, rng.uniform(*self.unit_cost_range, n))
        goodwill = np.where(env, cfg.lost_sales_cost, rng.uniform(*self.goodwill_range, n))
        holding = np.where(env, cfg.holding_cost, np.exp(rng.uniform(*np.log(self.holding_range), n)))
        # the env's initial stock (on hand U[0, 40], each slot U[0, 20] at its level of 10), in units of the level
        onhand = level * rng.uniform(0.0, 4.0, n)
        pipeline = level[:, None] * rng.uniform(0.0, 2.0, (n, LEAD_LIMIT))
        return {"demand": demand, "day0": day0, "level": level, "lead_time": lead, "unit_cost": unit,
                "goodwill": goodwill, "holding": holding, "onhand": onhand, "pipeline": pipeline}


class DemandAverages:
    """Per stream: exponentially weighted averages of the demand seen (`ALPHAS`), the base forecast's mean absolute
    one-step error and the days seen; `observe` once a day, the first day starts every average at its demand."""

    def __init__(self, n: int):
        self.n = int(n)
        self.reset()

    def reset(self, idx=None) -> None:
        if idx is None:
            self.avg = np.zeros((self.n, len(ALPHAS)))
            self.base = np.zeros(self.n)
            self.error = np.zeros(self.n)
            self.seen = np.zeros(self.n)
            self.last = np.zeros(self.n)
            return
        for a in (self.avg, self.base, self.error, self.seen, self.last):
            a[idx] = 0.0

    def observe(self, demand: np.ndarray) -> None:
        d = np.maximum(np.asarray(demand, dtype=np.float64), 0.0)
        first = self.seen == 0
        err = np.abs(d - self.base)
        self.error = np.where(first, 0.2 * d, (1 - ERROR_ALPHA) * self.error + ERROR_ALPHA * err)
        a = np.asarray(ALPHAS)[None, :]
        self.avg = np.where(first[:, None], d[:, None], a * d[:, None] + (1 - a) * self.avg)
        self.base = np.where(first, d, BASE_ALPHA * d + (1 - BASE_ALPHA) * self.base)
        self.last = d
        self.seen = self.seen + 1

    def inputs(self, tomorrow: np.ndarray, lead_time: np.ndarray, ratio: np.ndarray) -> np.ndarray:
        """The network's input (n, IN_DIM) for ordering today: `tomorrow` the calendar day after today, `ratio`
        (price - unit cost + goodwill) / holding."""
        ref = self.avg[:, REFERENCE][:, None] + TINY
        others = np.column_stack([np.delete(self.avg, REFERENCE, axis=1), self.last])
        logs = np.clip(np.log((others + TINY) / ref), -4.0, 4.0)
        err = np.minimum(self.error[:, None] / ref, 5.0)
        angle = 2 * np.pi * np.asarray(tomorrow)[:, None] / np.asarray(CALENDAR_PERIODS)[None, :]
        lead = np.asarray(lead_time, dtype=np.float64)[:, None]
        return np.column_stack([logs, err, np.cos(angle), np.sin(angle), np.minimum(self.seen, WARM_DAYS)[:, None]
                                / WARM_DAYS, lead / LEAD_LIMIT, 1 / (lead + 1),
                                np.log(np.asarray(ratio, dtype=np.float64))[:, None] / 3]).astype(np.float32)


class ResidualNet(nn.Module):
    """o from the inputs; the last layer starts at zero weights and o = log(theta0): the EWMA rule."""

    def __init__(self, in_dim: int, hidden: tuple[int, ...], theta0: float):
        super().__init__()
        self.net = tanh_mlp(in_dim, hidden, (float(np.log(theta0)),))

    def forward(self, x):
        return self.net(x)[:, 0].clamp(-3.0, 3.0)


def belief_vae(path: str | Path):
    """The context VAE of a COGOL policy file of the 1-SKU seasonal warehouse (situation: demand, calendar)."""
    from cogol_ros.learn.policy import Policy

    vae = Policy.load(path).vae
    if vae is None or vae.config.situation_dim != 3:
        raise ValueError(f"{path}: a belief needs a COGOL policy file of the 1-SKU seasonal warehouse (a VAE over "
                         f"demand_0, calendar_cos, calendar_sin)")
    return vae.eval()


class Beliefs:
    """COGOL's streaming belief per SKU stream, fed the demand in units of the stream's slow average x `level`."""

    def __init__(self, vae, n: int, level: float):
        from cogol_ros.learn.belief import StreamingBelief

        self.stream, self.level = StreamingBelief(vae, n), float(level)

    @property
    def dim(self) -> int:
        return self.stream.dim

    def reset(self, idx=None) -> None:
        self.stream.reset(idx)

    def update(self, demand: np.ndarray, averages: "DemandAverages", today: np.ndarray) -> np.ndarray:
        """The beliefs (n, dim) after today's demand (`averages` has observed it)."""
        scaled = np.maximum(demand, 0.0) * self.level / (averages.avg[:, 0] + TINY)
        angle = 2 * np.pi * np.asarray(today) / DAYS_PER_YEAR
        return self.stream.update(np.column_stack([scaled, np.cos(angle), np.sin(angle)])).astype(np.float32)


@dataclass
class SeasonalHindsightConfig:
    """One training run (every field saved in its checkpoint)."""

    family: dict[str, Any] = field(default_factory=lambda: SeasonFamily().to_dict())
    episodes: int = 300
    envs: int = 256
    episode_length: int = EPISODE_LENGTH
    window: int = 50
    hidden: tuple[int, ...] = (64, 64)
    theta0: float = 1.12
    """The start: an EWMA order-up-to rule with this theta (the shipped `inventory_ewma.json` has 1.12)."""
    lr: float = 2e-3
    save_every: int = 10
    seed: int = 0
    belief: str | None = None
    """A COGOL policy file of the 1-SKU seasonal warehouse (e.g. cogol_ros/assets/inventory_cogol.safetensors): its
    VAE streams a belief per SKU from the situation with the demand in units of the SKU's slow average x
    `belief_level` (so the belief sees every scale as its training levels), and the belief is an input."""
    belief_level: float = 15.0

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        SeasonFamily.of(self.family)
        if not self.belief_level > 0:
            raise ValueError(f"SeasonalHindsightConfig.belief_level must be > 0, got {self.belief_level}")
        for name in ("episodes", "envs", "episode_length", "window", "save_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SeasonalHindsightConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.theta0 > 0:
            raise ValueError(f"SeasonalHindsightConfig.theta0 must be > 0, got {self.theta0}")


class SeasonalPlant:
    """`envs.inventory.InventoryVec`'s plant in torch over n streams (one SKU each), differentiable in the orders:
    the shipment due arrives, sales = min(stock, demand), the order enters the pipeline L - 1 days out."""

    def __init__(self, drawn: dict[str, np.ndarray]):
        n = len(drawn["lead_time"])
        self.lead = np.asarray(drawn["lead_time"], dtype=np.int64)
        width = int(self.lead.max())
        self.slot = torch.zeros(n, width)
        self.slot[torch.arange(n), torch.as_tensor(self.lead - 1)] = 1.0
        self.active = (torch.arange(width)[None, :] < torch.as_tensor(self.lead)[:, None]).float()
        self.onhand = torch.as_tensor(drawn["onhand"], dtype=torch.float32)
        self.pipeline = torch.as_tensor(drawn["pipeline"][:, :width], dtype=torch.float32) * self.active
        self.unit, self.goodwill, self.holding = (torch.as_tensor(drawn[k], dtype=torch.float32)
                                                  for k in ("unit_cost", "goodwill", "holding"))

    def detach(self) -> None:
        self.onhand, self.pipeline = self.onhand.detach(), self.pipeline.detach()

    @property
    def position(self) -> torch.Tensor:
        return self.onhand + self.pipeline.sum(-1)

    def step(self, order: torch.Tensor, demand: torch.Tensor) -> torch.Tensor:
        """The day's profit (price 1), as the env's reward."""
        available = self.onhand + self.pipeline[:, 0]
        sales = torch.minimum(available, demand)
        self.onhand = available - sales
        shifted = torch.cat([self.pipeline[:, 1:], torch.zeros_like(self.pipeline[:, :1])], dim=1)
        self.pipeline = shifted + order[:, None] * self.slot
        return sales - self.unit * order - self.holding * self.onhand - self.goodwill * (demand - sales)


def run_episode(net: ResidualNet, cfg: SeasonalHindsightConfig, rng: np.random.Generator,
                opt: torch.optim.Optimizer | None = None, drawn: dict[str, np.ndarray] | None = None,
                vae=None) -> float:
    """One batch of episodes (of the family, or the given `drawn` paths; with `vae`, its belief an input); with `opt`,
    a gradient step every `window` days. Returns the mean loss: minus the profit per day, in units of each path's
    level."""
    if drawn is None:
        drawn = SeasonFamily.of(cfg.family).sample(cfg.envs, cfg.episode_length, rng)
    n, length = drawn["demand"].shape
    plant = SeasonalPlant(drawn)
    avg = DemandAverages(n)
    lead = drawn["lead_time"]
    ratio = (1.0 - drawn["unit_cost"] + drawn["goodwill"]) / drawn["holding"]
    norm = torch.as_tensor(drawn["level"], dtype=torch.float32)
    beliefs = Beliefs(vae, n, cfg.belief_level) if vae is not None else None
    total, losses = 0, []
    for t0 in range(0, length, cfg.window):
        plant.detach()
        chunk = []
        for t in range(t0, min(t0 + cfg.window, length)):
            d = drawn["demand"][:, t]
            avg.observe(d)
            x = avg.inputs((drawn["day0"] + t + 1) % DAYS_PER_YEAR, lead, ratio)
            if beliefs is not None:
                x = np.column_stack([x, beliefs.update(d, avg, (drawn["day0"] + t) % DAYS_PER_YEAR)])
            x = torch.from_numpy(x)
            target = torch.as_tensor((lead + 1) * avg.base, dtype=torch.float32) * torch.exp(net(x))
            q = torch.relu(target - plant.position)
            chunk.append(-plant.step(q, torch.as_tensor(d, dtype=torch.float32)) / norm)
        losses.append(window_step(chunk, net, opt))
        total += len(chunk)
    return float(sum(losses) / total)


def train(cfg: SeasonalHindsightConfig, out_dir: str | Path, progress: bool = True) -> Path:
    """Train into out_dir (resuming its resume file; a finished run of the same config returns at once); writes
    policy.safetensors and train.json. Returns the policy path."""
    parts: dict[str, Any] = {}

    def build() -> ResidualNet:  # the VAE first: loading it draws from torch's seeded generator before the network
        parts["vae"] = vae = belief_vae(cfg.belief) if cfg.belief else None
        return ResidualNet(IN_DIM + (vae.belief_dim if vae is not None else 0), cfg.hidden, cfg.theta0)

    return train_run(cfg, out_dir, build, lambda net, opt, rng: run_episode(net, cfg, rng, opt, vae=parts["vae"]),
                     lambda net, path: SeasonalHindsightPolicy(net, cfg, vae=parts["vae"]).save(path),
                     "seasonal-hindsight-resume", "seasonal hindsight", progress)


class SeasonalHindsightPolicy:
    """The deployable learner on the seasonal warehouse: its demand averages per SKU and its orders, stepped once a
    day on (state, situation) of an `inventory` env whose action is the order (`action="order_quantity"`), reset
    per episode, as the policy node runs a rule. The orders are the env's: it clips them at its `max_order`."""

    algo = "seasonal-hindsight"

    def __init__(self, net: ResidualNet, cfg: SeasonalHindsightConfig, num_streams: int = 1, num_skus: int = 1,
                 lead_time: int = 2, max_order: float = MAX_ORDER, config: InventoryConfig | None = None, vae=None):
        self.net, self.cfg, self.vae = net.eval(), cfg, vae
        self.num_streams, self.num_skus, self.lead_time = int(num_streams), int(num_skus), int(lead_time)
        self.economics = config or InventoryConfig()
        sizes = {"num_skus": self.num_skus, "lead_time": self.lead_time, "max_order": float(max_order)}
        self.max_order = sizes["max_order"]
        # the env's kwargs as a rule file writes them: the defaults left out (a paired backtest compares them)
        self.env_kwargs = {"action": "order_quantity", **{k: v for k, v in sizes.items() if v != DEFAULT_SIZES[k]}}
        self.spec = make_spec(**self.env_kwargs)
        self.safe_action = self.spec.safe_action()
        from cogol_ros.inventory.agent_meta import situational_input

        self.input = situational_input(self.spec)
        e = self.economics
        if not e.holding_cost > 0:
            raise ValueError(f"{self.algo}: the holding cost must be > 0 (its inputs read (price - unit cost + "
                             f"goodwill) / holding), got {e.holding_cost}")
        self.ratio = (e.price - e.unit_cost + e.lost_sales_cost) / e.holding_cost
        self.reset()

    @property
    def meta(self) -> dict[str, Any]:
        from cogol_ros.inventory.agent_meta import spec_meta

        return {"algo": self.algo, **spec_meta(self.spec, self.env_kwargs), "belief": False}

    def with_streams(self, n: int) -> "SeasonalHindsightPolicy":
        return SeasonalHindsightPolicy(self.net, self.cfg, n, self.num_skus, self.lead_time,
                                       self.max_order, self.economics, self.vae)

    def reset(self, idx=None) -> None:
        n = self.num_streams * self.num_skus
        if idx is None:
            self.averages = DemandAverages(n)
            self.beliefs = Beliefs(self.vae, n, self.cfg.belief_level) if self.vae is not None else None
            return
        rows = np.arange(self.num_streams)[idx]
        streams = (rows[:, None] * self.num_skus + np.arange(self.num_skus)[None, :]).ravel()
        self.averages.reset(streams)
        if self.beliefs is not None:
            self.beliefs.reset(streams)

    def update_belief(self, situation) -> np.ndarray:
        return np.zeros((self.num_streams, 0))

    def step(self, state, situation, z=None) -> np.ndarray:
        """The orders (n, k) of today, after taking in today's demand (the situation)."""
        s = np.atleast_2d(np.asarray(state, dtype=np.float64))
        c = np.atleast_2d(np.asarray(situation, dtype=np.float64))
        n, k = self.num_streams, self.num_skus
        if s.shape != (n, self.spec.state_dim) or not np.all(np.isfinite(s)):
            raise ValueError(f"{self.algo}: state must be finite ({n}, {self.spec.state_dim}), got {s.shape}")
        if c.shape != (n, self.spec.situation_dim) or not np.all(np.isfinite(c)):
            raise ValueError(f"{self.algo}: situation must be finite ({n}, {self.spec.situation_dim}), got {c.shape}")
        demand = np.maximum(c[:, :k], 0.0).ravel()
        self.averages.observe(demand)
        today = np.repeat(calendar_day(c), k)
        lead = np.full(n * k, self.lead_time)
        x = self.averages.inputs((today + 1) % DAYS_PER_YEAR, lead, np.full(n * k, self.ratio))
        if self.beliefs is not None:
            x = np.column_stack([x, self.beliefs.update(demand, self.averages, today)])
        x = torch.from_numpy(x)
        with torch.inference_mode():
            o = self.net(x).double().numpy()
        target = (self.lead_time + 1) * self.averages.base * np.exp(o)
        position = inventory_position(s, k, self.lead_time).ravel()
        return np.clip(target - position, 0.0, self.max_order).reshape(n, k)

    __call__ = step

    def save(self, path: Path) -> None:
        """The network and, with a belief, the VAE (the file is the whole agent)."""
        tensors = {f"net.{k}": v for k, v in self.net.state_dict().items()}
        meta = {"algo": self.algo, "config": json.loads(json.dumps(asdict(self.cfg), default=list)),
                "in_dim": self.net.net[0].in_features, "env_kwargs": self.env_kwargs,
                "economics": asdict(self.economics)}
        if self.vae is not None:
            tensors.update({f"vae.{k}": v for k, v in self.vae.state_dict().items()})
            meta["vae"] = json.loads(json.dumps(asdict(self.vae.config), default=list))
        checkpoint.save(path, tensors, meta, kind="seasonal-hindsight-policy")

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1, **env_kwargs) -> "SeasonalHindsightPolicy":
        """The policy of a checkpoint, for num_skus / lead_time / max_order / config (economics) given, else the
        saved ones."""
        tensors, meta = checkpoint.load(path, kind="seasonal-hindsight-policy")
        cfg = SeasonalHindsightConfig(**meta["config"])
        net = ResidualNet(int(meta["in_dim"]), cfg.hidden, cfg.theta0)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        vae = None
        if "vae" in meta:
            from cogol_ros.learn.vae import ContextVAE, VAEConfig

            vae = ContextVAE(VAEConfig(**meta["vae"]))
            vae.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("vae.")})
            vae.eval()
        saved = {k: v for k, v in meta.get("env_kwargs", {}).items() if k in ("num_skus", "lead_time", "max_order")}
        if "economics" in meta:
            saved["config"] = InventoryConfig(**meta["economics"])
        return cls(net, cfg, num_streams, **{**saved, **env_kwargs}, vae=vae)


def replay_paths(demand: np.ndarray, days: np.ndarray, episodes: int, length: int, lead_time: int,
                 economics: InventoryConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Windows of a warehouse's own history (k series x D days of demand, `days` the calendar day of each: (D,) shared
    or (k, D) per series) as training paths at its economics: the off-dynamics data of a target warehouse (no
    interaction with it)."""
    d = np.asarray(demand, dtype=np.float64)
    k, total = d.shape
    days = np.broadcast_to(np.asarray(days), (k, total))
    length = min(length, total)
    sku = rng.integers(0, k, episodes)
    start = rng.integers(0, total - length + 1, episodes)
    paths = np.stack([d[j, s:s + length] for j, s in zip(sku, start)])
    level = np.maximum(d.mean(-1), 1e-3)[sku]
    return {"demand": paths, "day0": days[sku, start] % DAYS_PER_YEAR, "level": level,
            "lead_time": np.full(episodes, int(lead_time)), "unit_cost": np.full(episodes, economics.unit_cost),
            "goodwill": np.full(episodes, economics.lost_sales_cost),
            "holding": np.full(episodes, economics.holding_cost),
            "onhand": level * rng.uniform(0.0, 4.0, episodes),
            "pipeline": level[:, None] * rng.uniform(0.0, 2.0, (episodes, LEAD_LIMIT))}


@torch.inference_mode()
def imagined_paths(vae, sequences: np.ndarray, paths: int, length: int, rng: np.random.Generator
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The paper's off-dynamics data as COGOL makes it: demand paths imagined by the VAE's decoder,
    c~_t+1 ~ p_theta(c | c~_t, z~), with z~ drawn from the belief q_phi(z | c_1:T) after each of the target's recorded
    sequences (M, T, 3: demand, calendar) and the calendar advanced a day a step. Returns demand (paths, length) and
    the calendar day of each (paths, length)."""
    seqs = np.asarray(sequences, dtype=np.float64)
    if seqs.ndim != 3 or seqs.shape[2] != 3 or len(seqs) == 0:
        raise ValueError(f"imagined paths: expected (M, T, 3) sequences (demand_0, calendar_cos, calendar_sin), got "
                         f"{seqs.shape}")
    mean, logvar = vae.beliefs(seqs)
    pick = rng.integers(0, len(seqs), paths)
    mu, sd = mean[pick, -1], torch.exp(0.5 * logvar[pick, -1])
    z = mu + sd * torch.as_tensor(rng.standard_normal(tuple(mu.shape)), dtype=mu.dtype)
    start = seqs[pick, rng.integers(0, seqs.shape[1], paths)]
    day = calendar_day(start)
    c = torch.as_tensor(start, dtype=torch.float32)
    demand, days = np.empty((paths, length)), np.empty((paths, length), dtype=np.int64)
    for t in range(length):
        demand[:, t], days[:, t] = np.maximum(c[:, 0].double().numpy(), 0.0), day
        day = (day + 1) % DAYS_PER_YEAR
        nxt = vae.sample_next(c, z, rng)
        angle = torch.as_tensor(2 * np.pi * day / DAYS_PER_YEAR, dtype=torch.float32)
        c = torch.stack([nxt[:, 0].clamp(min=0.0), torch.cos(angle), torch.sin(angle)], dim=1)
    return demand, days


def adapt(policy: SeasonalHindsightPolicy, demand: np.ndarray, days: np.ndarray, episodes: int = 30,
          envs: int = 64, lr: float = 1e-3, seed: int = 0) -> tuple[SeasonalHindsightPolicy, list[float]]:
    """Fine-tune a trained policy on a target warehouse's recorded demand through the known plant (no interaction):
    the paper's off-dynamics learning done with the plant in place of a learned model. Returns a copy and the loss
    per episode."""
    net = copy.deepcopy(policy.net).train()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    run_cfg = SeasonalHindsightConfig(**{**asdict(policy.cfg), "hidden": policy.cfg.hidden})
    losses = []
    for ep in range(episodes):
        rng = np.random.default_rng([seed, ep])
        drawn = replay_paths(demand, days, envs, run_cfg.episode_length, policy.lead_time, policy.economics, rng)
        losses.append(run_episode(net, run_cfg, rng, opt, drawn, policy.vae))
    out = policy.with_streams(policy.num_streams)
    out.net = net.eval()
    return out, losses
