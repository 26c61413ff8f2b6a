"""The hindsight (differentiable-plant) learner in the SKU's own units: one network for any scale, lead time
and history shape, trained by backpropagating simulated lost-sales costs through the plant.

Why a second hindsight learner: `hindsight_po` reads a Kaplan-Meier estimate on an integer grid of 256 values,
takes log(mean / 10) as an input, pads lead times to 10 and orders at most 60: trained on means 4-20, it breaks
above ~25 a period. Here every input is unitless and every output is relative to the demand estimate:

- the estimate is `demand_estimate.CensoredDemand` (forgetting, a change detector, growth under stock-outs, a
  weekly profile), stepped on the sales and stock-outs as the deployed policy sees them;
- the inputs are its `features` (spread, trend, seasonal ratio, observations, stock-out share and run,
  granularity), L / 30, log(p / h) and 1 / (L + 1);
- the order is capped base-stock with S = mean + o_1 sd of the next L + 1 periods' forecast demand and
  r = mean + o_2 sd of this period's, rounded to a unit (straight-through), never clipped by a constant.

Training draws histories as warehouses have them (`HistoryFamily`): means log-uniform over 0.05-10,000, Poisson or
over-dispersed (negative binomial), weekly profiles, level shifts, trends and promotion spikes, lead times 0-30,
p / h from 1.5 to 40; costs are counted per unit of the path's mean demand, so every problem weighs the same.
Episodes start cold (no stock, the estimate's prior); each batch's demand comes from its own generator, so a
resumed run is the run that would have been.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from cogol_ros.config_json import from_json, to_json
from cogol_ros.envs.lost_sales import LEAD_TIME_LIMIT, capped_base_stock, read_state
from cogol_ros.inventory.demand_estimate import FEATURES, CensoredDemand, EstimateConfig
from cogol_ros.inventory.hindsight_po import LevelCapNet, TorchPlant, order_of, train_run, window_step
from cogol_ros.learn import checkpoint

WEEK = 7
NO_CAP = 10 ** 9
"""The order bound of the deployed spec: none that demand could reach."""


@dataclass(frozen=True)
class HistoryFamily:
    """Demand histories drawn per training path (frozen: part of a run's config)."""

    mean_range: tuple[float, float] = (0.05, 10000.0)
    poisson_probability: float = 0.4
    dispersion_range: tuple[float, float] = (0.5, 30.0)
    """Negative binomial size k, log-uniform (variance m + m^2 / k)."""
    weekly_probability: float = 0.35
    weekly_sd: float = 0.35
    """Log-sd of a weekly profile's days."""
    shift_probability: float = 0.3
    shift_range: tuple[float, float] = (0.4, 2.5)
    """A level shift's factor, log-uniform, at a uniform time in the middle 60% of the path."""
    trend_probability: float = 0.2
    trend_range: float = 0.8
    """A trend multiplies demand by exp(g t / T), g uniform in [-this, this]."""
    promo_rate: float = 0.01
    """Per day, the chance of a promotion spike (2-4 x demand that day)."""
    prior_sd: float = 0.7
    """A path's prior (the estimate before its first sale) is its mean x exp(N(0, prior_sd^2)): a planner's
    guess or the SKU's earlier history ..."""
    protocol_prior_probability: float = 0.3
    """... or, with this probability, the lost-sales protocol's prior of 12 a period (a blind cold start)."""
    lead_times: tuple[int, int] = (0, LEAD_TIME_LIMIT)
    ratio_range: tuple[float, float] = (1.5, 40.0)
    """p / h, log-uniform (h = 1)."""
    stationary_probability: float = 0.0
    """The share of paths drawn instead as the lost-sales benchmark family draws its problems
    (`lost_sales_problems.ProblemDistribution`'s ranges: stationary, no promotion, mean 4-20, Poisson or negative
    binomial with size 1-25 (1: as dispersed as geometric), L 0-10, p / h 2-20): the region where a steady heavy-tailed
    demand rewards a tight cap, which the broad draws above visit in about 2% of paths."""
    stationary_means: tuple[float, float] = (4.0, 20.0)
    """The stationary paths' mean, log-uniform: the benchmark family's by default; a wider range puts the steady
    demand of fast movers (Poisson at a mean of 500 has a CV of 0.045, which no benchmark-family path has) in too."""
    stationary_lead_times: tuple[int, int] = (0, 10)
    """The stationary paths' lead times, uniform (the benchmark family's by default)."""
    stationary_wide_share: float = 1.0
    """The share of the stationary paths drawn at `stationary_means` and `stationary_lead_times`; the rest keep the
    benchmark family's (means 4-20, L 0-10), so a wide range can be added without thinning the benchmark's region."""

    def __post_init__(self):
        lo, hi = self.stationary_means
        if not 0 < lo <= hi:
            raise ValueError(f"HistoryFamily.stationary_means must be 0 < lo <= hi, got {self.stationary_means}")
        if not 0.0 <= self.stationary_wide_share <= 1.0:
            raise ValueError(f"HistoryFamily.stationary_wide_share must be in [0, 1], got {self.stationary_wide_share}")
        lo, hi = self.stationary_lead_times
        if not (int(lo) == lo and int(hi) == hi and 0 <= lo <= hi <= LEAD_TIME_LIMIT):
            raise ValueError(f"HistoryFamily.stationary_lead_times must be integers 0 <= lo <= hi <= "
                             f"{LEAD_TIME_LIMIT}, got {self.stationary_lead_times}")

    def to_dict(self) -> dict[str, Any]:
        return to_json(self)

    @classmethod
    def of(cls, value: "HistoryFamily | dict[str, Any]") -> "HistoryFamily":
        return from_json(cls, value)

    def sample(self, n: int, length: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """n paths: integer demand (n, T), their mean rates (n, T), L, p (h = 1)."""
        lo, hi = np.log(self.mean_range)
        base = np.exp(rng.uniform(lo, hi, n))
        t = np.arange(length)[None, :]
        rate = np.repeat(base[:, None], length, axis=1)
        weekly = rng.random(n) < self.weekly_probability
        prof = np.exp(rng.normal(0.0, self.weekly_sd, (n, WEEK)))
        prof /= prof.mean(-1, keepdims=True)
        rate *= np.where(weekly[:, None], prof[:, t[0] % WEEK], 1.0)
        shift = rng.random(n) < self.shift_probability
        at = rng.integers(int(0.2 * length), max(int(0.8 * length), int(0.2 * length) + 1), n)
        factor = np.exp(rng.uniform(*np.log(self.shift_range), n))
        rate *= np.where(shift[:, None] & (t >= at[:, None]), factor[:, None], 1.0)
        trend = rng.random(n) < self.trend_probability
        g = rng.uniform(-self.trend_range, self.trend_range, n)
        rate *= np.where(trend[:, None], np.exp(g[:, None] * t / length), 1.0)
        promo = rng.random((n, length)) < self.promo_rate
        rate *= np.where(promo, rng.uniform(2.0, 4.0, (n, length)), 1.0)
        poisson = rng.random(n) < self.poisson_probability
        size = np.exp(rng.uniform(*np.log(self.dispersion_range), n))
        lam = np.where(poisson[:, None], rate, rng.gamma(size[:, None] * np.ones((1, length)), 1.0) * rate / size[:, None])
        demand = rng.poisson(lam).astype(np.int64)
        lead = rng.integers(self.lead_times[0], self.lead_times[1] + 1, n)
        penalty = np.exp(rng.uniform(*np.log(self.ratio_range), n))
        prior = np.where(rng.random(n) < self.protocol_prior_probability, 12.0,
                         base * np.exp(rng.normal(0.0, self.prior_sd, n)))
        out = {"demand": demand, "rate": rate, "lead_time": lead, "penalty": penalty, "prior": prior}
        if self.stationary_probability > 0:  # drawn after the broad paths: a share of 0 leaves them as they were
            pick = rng.random(n) < self.stationary_probability
            steady = self._stationary(n, length, rng, self.stationary_means, self.stationary_lead_times)
            if self.stationary_wide_share < 1.0:  # drawn only then: a share of 1 leaves the draws as they were
                narrow = self._stationary(n, length, rng)
                wide = rng.random(n) < self.stationary_wide_share
                steady = {k: np.where(wide[:, None] if v.ndim == 2 else wide, v, narrow[k]) for k, v in steady.items()}
            for k in out:
                out[k] = np.where(pick[:, None] if out[k].ndim == 2 else pick, steady[k], out[k])
        return out

    @staticmethod
    def _stationary(n: int, length: int, rng: np.random.Generator, means: tuple[float, float] = (4.0, 20.0),
                    leads: tuple[int, int] = (0, 10)) -> dict[str, np.ndarray]:
        """n stationary paths (`stationary_probability`): the benchmark family's dispersion, p / h and priors, the
        means and lead times given."""
        base = np.exp(rng.uniform(np.log(means[0]), np.log(means[1]), n))
        rate = np.repeat(base[:, None], length, axis=1)
        size = np.exp(rng.uniform(0.0, np.log(25.0), n))
        poisson = rng.random(n) < 1.0 / 3.0
        lam = np.where(poisson[:, None], rate, rng.gamma(size[:, None] * np.ones((1, length)), 1.0) * rate / size[:, None])
        prior = np.where(rng.random(n) < 0.5, 12.0, base * np.exp(rng.normal(0.0, 0.7, n)))
        return {"demand": rng.poisson(lam).astype(np.int64), "rate": rate, "lead_time": rng.integers(leads[0], leads[1] + 1, n),
                "penalty": np.exp(rng.uniform(np.log(2.0), np.log(20.0), n)), "prior": prior}


@dataclass
class ScaledHindsightConfig:
    """One training run (every field saved in its checkpoint)."""

    family: dict[str, Any] = field(default_factory=lambda: HistoryFamily().to_dict())
    estimate: dict[str, Any] = field(default_factory=dict)
    """`EstimateConfig` fields over its defaults (the cycle is a week)."""
    episodes: int = 250
    envs: int = 192
    episode_length: int = 400
    window: int = 50
    hidden: tuple[int, ...] = (64, 64)
    lr: float = 3e-3
    save_every: int = 10
    seed: int = 0

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        HistoryFamily.of(self.family)
        self.estimate_config()
        for name in ("episodes", "envs", "episode_length", "window", "save_every"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ScaledHindsightConfig.{name} must be >= 1, got {getattr(self, name)}")

    def estimate_config(self) -> EstimateConfig:
        return EstimateConfig(**{"cycle": WEEK, **self.estimate})


IN_DIM = FEATURES + 5


def inputs(est: CensoredDemand, phase, lead_time, penalty, holding) -> np.ndarray:
    """The network's input (n, IN_DIM): the estimate's unitless features, L / 30, log(p / h) / 3, 1 / (L + 1), and
    the coefficients of variation of the forecasts the order is built on (`forecasts`: lead time, this period)."""
    lead = np.asarray(lead_time, dtype=np.float64)
    ratio = np.asarray(penalty, dtype=np.float64) / np.asarray(holding, dtype=np.float64)
    f = forecasts(est, phase, lead.astype(np.int64))
    return np.column_stack([est.features(phase, lead.astype(np.int64)), lead / LEAD_TIME_LIMIT, np.log(ratio) / 3.0,
                            1.0 / (lead + 1.0), np.minimum(f[:, 1] / f[:, 0], 5.0),
                            np.minimum(f[:, 3] / f[:, 2], 5.0)]).astype(np.float32)


def level_cap(out: torch.Tensor, f: torch.Tensor):
    """S = mean + z sd of the next L + 1 periods' demand and r = mean + c sd of this period's, (z, c) the network's
    outputs: the newsvendor's structure, so that the answer is a function of p / h, L and the demand's shape, not of
    its scale (a multiple of the mean would have to learn 1 / sqrt(mean) for Poisson demand)."""
    o = out.clamp(-3.0, 6.0)
    return torch.clamp(f[:, 0] + o[:, 0] * f[:, 1], min=0.0), torch.clamp(f[:, 2] + o[:, 1] * f[:, 3], min=0.0)


def forecasts(est: CensoredDemand, phase, lead_time) -> np.ndarray:
    """(mean, sd) of the next L + 1 periods' demand and of this one's, per stream (n, 4); the variance is at least
    the mean (a count's), the means floored so a dead SKU can restart."""
    lead_mean, lead_var = est.lead_demand(phase, lead_time)
    now, now_var = est.lead_demand(phase, 0)
    lead_mean, now = np.maximum(lead_mean, 1e-6), np.maximum(now, 1e-6)
    return np.column_stack([lead_mean, np.sqrt(np.maximum(lead_var, lead_mean)), now,
                            np.sqrt(np.maximum(now_var, now))])


def make_net(hidden: tuple[int, ...]) -> LevelCapNet:
    """The network, its last layer starting at z = 1.3 (about the 0.9 fractile) and c = 1."""
    net = LevelCapNet(IN_DIM, hidden)
    with torch.no_grad():
        net.net[-1].bias.copy_(torch.tensor([1.3, 1.0]))
    return net


def run_episode(net: LevelCapNet, cfg: ScaledHindsightConfig, rng: np.random.Generator,
                opt: torch.optim.Optimizer | None = None, drawn: dict[str, np.ndarray] | None = None) -> float:
    """One batch of cold starts (of the family, or the given `drawn` paths: demand, rate, lead_time, penalty, prior
    and optionally holding); with `opt`, a gradient step every `window` periods. Returns the mean cost per period
    in units of each path's mean demand."""
    if drawn is None:
        drawn = HistoryFamily.of(cfg.family).sample(cfg.envs, cfg.episode_length, rng)
    n, length = drawn["demand"].shape
    lead, pen = drawn["lead_time"], drawn["penalty"]
    hold = drawn.get("holding", np.ones(n))
    plant = TorchPlant(lead, pen, hold, LEAD_TIME_LIMIT)
    est = CensoredDemand(n, cfg.estimate_config())
    est.level[:], est.var[:] = drawn["prior"], drawn["prior"]
    est.growth = est.cfg.growth / (lead + 1.0)
    # cost per unit of mean demand, floored at half a unit: a slow mover's cold start weighs, but does not swamp
    norm = torch.as_tensor(np.maximum(drawn["rate"].mean(-1), 0.5), dtype=torch.float32)
    total, losses = 0, []
    for t0 in range(0, length, cfg.window):
        plant.detach()
        chunk = []
        for t in range(t0, min(t0 + cfg.window, length)):
            ph = t % WEEK
            x = torch.from_numpy(inputs(est, ph, lead, pen, hold))
            level, cap = level_cap(net(x), torch.as_tensor(forecasts(est, ph, lead), dtype=torch.float32))
            q = order_of(level, cap, plant.position, NO_CAP)
            cost, sales, stockout = plant.step(q, torch.as_tensor(drawn["demand"][:, t], dtype=torch.float32))
            chunk.append(cost / norm)
            est.observe(sales.numpy().astype(np.float64), stockout.numpy(), ph)
        losses.append(window_step(chunk, net, opt))
        total += len(chunk)
    return float(sum(losses) / total)


def train(cfg: ScaledHindsightConfig, out_dir: str | Path, progress: bool = True) -> Path:
    """Train into out_dir (resuming its resume file; a finished run of the same config returns at once); writes
    policy.safetensors and train.json. Returns the policy path."""
    return train_run(cfg, out_dir, lambda: make_net(cfg.hidden), lambda net, opt, rng: run_episode(net, cfg, rng, opt),
                     lambda net, path: ScaledHindsightPolicy(net, cfg).save(path), "scaled-hindsight-resume",
                     "scaled hindsight", progress)


class ScaledHindsightPolicy:
    """The deployable learner: its demand estimate per stream and its capped base-stock orders, stepped once per
    period on (state, situation) of the lost-sales env (censored observation), reset per episode, as the policy
    node runs a rule."""

    algo = "scaled-hindsight"

    def __init__(self, net: LevelCapNet, cfg: ScaledHindsightConfig, num_streams: int = 1):
        from cogol_ros.envs.lost_sales_env import make_spec
        from cogol_ros.inventory.agent_meta import situational_input

        self.net, self.cfg, self.num_streams = net.eval(), cfg, int(num_streams)
        self.env_kwargs = {"observation": "censored", "max_order": NO_CAP, "max_lead_time": LEAD_TIME_LIMIT}
        self.spec = make_spec(**self.env_kwargs)
        self.safe_action = self.spec.safe_action()
        self.input = situational_input(self.spec)
        self.reset()

    @property
    def meta(self) -> dict[str, Any]:
        from cogol_ros.inventory.agent_meta import spec_meta

        return {"algo": self.algo, **spec_meta(self.spec, self.env_kwargs), "belief": False}

    def with_streams(self, n: int) -> "ScaledHindsightPolicy":
        return ScaledHindsightPolicy(self.net, self.cfg, n)

    def reset(self, idx=None) -> None:
        if idx is None:
            self.estimate = CensoredDemand(self.num_streams, self.cfg.estimate_config())
            self.t = np.zeros(self.num_streams, dtype=np.int64)
        else:
            self.estimate.reset(idx)
            self.t[idx] = 0

    def update_belief(self, situation) -> np.ndarray:
        return np.zeros((self.num_streams, 0))

    def step(self, state, situation, z=None) -> np.ndarray:
        """The orders (n, 1) of every stream's period, after taking in its situation (the period just played:
        sales, stock-out; none at a stream's first step)."""
        s = np.atleast_2d(np.asarray(state, dtype=np.float64))
        c = np.atleast_2d(np.asarray(situation, dtype=np.float64))
        if s.shape != (self.num_streams, self.spec.state_dim) or not np.all(np.isfinite(s)):
            raise ValueError(f"{self.algo}: state must be finite ({self.num_streams}, {self.spec.state_dim}), "
                             f"got {s.shape}")
        if c.shape != (self.num_streams, self.spec.situation_dim) or not np.all(np.isfinite(c)) or np.any(c[:, 0] < 0):
            raise ValueError(f"{self.algo}: situation must be finite ({self.num_streams}, "
                             f"{self.spec.situation_dim}) with sales >= 0, got {c.shape}")
        st = read_state(s)
        lead = st.lead_time
        self.estimate.growth = self.estimate.cfg.growth / (lead + 1.0)
        started = self.t > 0
        if started.any():
            # a stream's first step carries no period; the estimate's other streams see their own
            sales = np.where(started, c[:, 0], 0.0)
            flags = np.where(started, c[:, 1] > 0.5, True)  # an empty-shelf flag teaches nothing
            self.estimate.observe(sales, flags, (self.t - 1) % WEEK)
            if not started.all():  # a stream at its first step saw no period: it stays cold, as when it steps alone
                self.estimate.reset(np.flatnonzero(~started))
        pen, hold = st.penalty, st.holding
        ph = self.t % WEEK
        with torch.inference_mode():
            out = self.net(torch.from_numpy(inputs(self.estimate, ph, lead, pen, hold)))
            level, cap = level_cap(out.double(), torch.from_numpy(forecasts(self.estimate, ph, lead)))
        level, cap = level.numpy(), cap.numpy()
        self.t += 1
        q = capped_base_stock(level, st.position, cap)
        return np.rint(q)[:, None]

    __call__ = step

    def save(self, path: Path) -> None:
        checkpoint.save(path, {f"net.{k}": v for k, v in self.net.state_dict().items()},
                        {"algo": self.algo, "config": json.loads(json.dumps(asdict(self.cfg), default=list)),
                         "in_dim": IN_DIM}, kind="scaled-hindsight-policy")

    @classmethod
    def load(cls, path: str | Path, num_streams: int = 1) -> "ScaledHindsightPolicy":
        tensors, meta = checkpoint.load(path, kind="scaled-hindsight-policy")
        cfg = ScaledHindsightConfig(**meta["config"])
        net = LevelCapNet(int(meta["in_dim"]), cfg.hidden)
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        return cls(net, cfg, num_streams)


@dataclass(frozen=True)
class AdaptConfig:
    """Fine-tuning a trained policy on one warehouse's own history (no interaction with it)."""

    episodes: int = 30
    envs: int = 64
    episode_length: int = 200
    """Periods per replayed window (each from a random day of a random SKU's history)."""
    lr: float = 1e-3
    seed: int = 0


def adapt(policy: ScaledHindsightPolicy, demand: np.ndarray, lead_time: int, penalty: float, holding: float,
          cfg: AdaptConfig | None = None, progress: bool = False) -> tuple[ScaledHindsightPolicy, list[float]]:
    """The paper's off-dynamics learning for a warehouse: the target's recorded demand (k SKUs x D days, sold-out days
    imputed) is an exact simulator of any policy on it, so the policy's network is fine-tuned by backpropagating the
    replayed costs through the known plant, on windows of the history, at the warehouse's L, p and h. Returns the
    adapted policy (a copy) and the cost per episode."""
    import copy

    cfg = cfg or AdaptConfig()
    d = np.asarray(demand)
    k, days = d.shape
    length = min(cfg.episode_length, days)
    if days < 2 or length < 2:
        raise ValueError(f"adapt: the history needs at least 2 days, got {days}")
    net = copy.deepcopy(policy.net).train()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    run_cfg = ScaledHindsightConfig(**{**asdict(policy.cfg), "hidden": policy.cfg.hidden})
    costs = []
    for ep in range(cfg.episodes):
        rng = np.random.default_rng([cfg.seed, ep])
        sku = rng.integers(0, k, cfg.envs)
        start = rng.integers(0, days - length + 1, cfg.envs)
        paths = np.stack([d[j, s:s + length] for j, s in zip(sku, start)])
        rate = np.repeat(np.maximum(d.mean(-1), 1e-3)[sku][:, None], length, axis=1)
        drawn = {"demand": paths, "rate": rate, "lead_time": np.full(cfg.envs, int(lead_time)),
                 "penalty": np.full(cfg.envs, float(penalty)), "holding": np.full(cfg.envs, float(holding)),
                 "prior": np.maximum(d.mean(-1), 1e-3)[sku]}  # the warehouse knows its history: a warm start
        costs.append(run_episode(net, run_cfg, rng, opt, drawn))
        if progress:
            print(f"adapt ep {ep + 1}/{cfg.episodes}: cost {costs[-1]:.4f} per unit of mean demand", flush=True)
    return ScaledHindsightPolicy(net.eval(), policy.cfg, policy.num_streams), costs
