"""A distribution of lost-sales problems: what one learner over a family of instances trains on.

Each draw is one problem: a demand process z (family, mean or cycle of means, dispersion), a lead time L, a
lost-sales penalty p and a holding cost h. The env (`LostSalesVec(problems=...)`) draws one per environment at
every (auto)reset, so the agent meets a new problem each episode and has to infer its demand from what it
observes (the belief), while L, p and h are state channels it is told. The 16 instances of Lyu, Zhang & Xin
(2024) lie inside the support of the default distribution but are never singled out by it (see
`lab.reproduce.lost_sales_learned` for why each range is what it is).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cogol_ros.config_json import to_json
from cogol_ros.envs.demand_families import FAMILIES, MAX_CYCLE
from cogol_ros.envs.lost_sales import MAX_LEAD_TIME


def _pair(value, name: str, low: float = 0.0) -> tuple[float, float]:
    pair = tuple(float(v) for v in value)
    if len(pair) != 2 or not all(np.isfinite(pair)) or not low < pair[0] <= pair[1]:
        raise ValueError(f"ProblemDistribution.{name} must be (lo, hi) with {low:g} < lo <= hi, got {value!r}")
    return pair


@dataclass(frozen=True)
class ProblemDistribution:
    """Lost-sales problems drawn independently per environment and episode (frozen: part of a protocol)."""

    families: tuple[str, ...] = FAMILIES
    """Demand families drawn with equal probability."""
    mean_range: tuple[float, float] = (4.0, 20.0)
    """Mean demand per period, log-uniform in [lo, hi] (each period of a cycle its own draw)."""
    dispersion_range: tuple[float, float] = (1.0, 25.0)
    """Negative binomial size k, log-uniform (k = 1: as dispersed as geometric; large k: near Poisson)."""
    cycle_probability: float = 0.25
    """Probability that a problem has cyclic means (a cycle of 2..max_cycle periods), else stationary."""
    max_cycle: int = MAX_CYCLE
    penalty_range: tuple[float, float] = (2.0, 20.0)
    """Lost-sales penalty p, log-uniform."""
    lead_times: tuple[int, int] = (0, 10)
    """Lead time L, uniform on the integers lo..hi."""
    holding: float = 1.0
    """Holding cost h (fixed: costs are in units of h)."""

    def __post_init__(self):
        fams = tuple(self.families)
        if not fams or len(set(fams)) != len(fams) or any(f not in FAMILIES for f in fams):
            raise ValueError(f"ProblemDistribution.families must be distinct of {', '.join(FAMILIES)}, got {fams}")
        object.__setattr__(self, "families", fams)
        for name in ("mean_range", "dispersion_range", "penalty_range"):
            object.__setattr__(self, name, _pair(getattr(self, name), name))
        lo, hi = (int(v) for v in self.lead_times)
        if tuple(self.lead_times) != (lo, hi) or not 0 <= lo <= hi <= MAX_LEAD_TIME:
            raise ValueError(f"ProblemDistribution.lead_times must be integers 0 <= lo <= hi <= {MAX_LEAD_TIME}, "
                             f"got {self.lead_times!r}")
        object.__setattr__(self, "lead_times", (lo, hi))
        if not 0.0 <= self.cycle_probability <= 1.0:
            raise ValueError(f"ProblemDistribution.cycle_probability must be in [0, 1], got {self.cycle_probability}")
        if int(self.max_cycle) != self.max_cycle or not 2 <= self.max_cycle <= MAX_CYCLE:
            raise ValueError(f"ProblemDistribution.max_cycle must be an integer in 2..{MAX_CYCLE}, "
                             f"got {self.max_cycle}")
        if not (np.isfinite(self.holding) and self.holding > 0):
            raise ValueError(f"ProblemDistribution.holding must be > 0, got {self.holding}")

    @classmethod
    def of(cls, value: "ProblemDistribution | dict[str, Any]") -> "ProblemDistribution":
        """From itself or its dict (env kwargs are JSON in checkpoints)."""
        if isinstance(value, cls):
            return value
        if not isinstance(value, dict):
            raise TypeError(f"problems must be a ProblemDistribution or its dict, got {type(value).__name__}")
        return cls(**value)

    def to_dict(self) -> dict[str, Any]:
        return to_json(self)

    @property
    def max_lead_time(self) -> int:
        return self.lead_times[1]

    def sample(self, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """n problems: "z" (n, len(Z_NAMES)) rows as `lost_sales_env.z_of` writes them, "lead_time" (n,) int,
        "penalty" (n,), "holding" (n,)."""
        def log_uniform(lo_hi, size):
            lo, hi = np.log(lo_hi[0]), np.log(lo_hi[1])
            return np.exp(rng.uniform(lo, hi, size=size))

        family = rng.integers(len(self.families), size=n)
        codes = np.array([FAMILIES.index(f) for f in self.families])[family]
        cyclic = rng.random(n) < self.cycle_probability
        cycle = np.where(cyclic, rng.integers(2, self.max_cycle + 1, size=n), 1)
        means = log_uniform(self.mean_range, (n, MAX_CYCLE))
        means = np.where(np.arange(MAX_CYCLE)[None, :] < cycle[:, None], means,
                         means[np.arange(n), cycle - 1][:, None])  # past the cycle: its last mean, as z_of pads
        dispersion = np.where(codes == FAMILIES.index("negative_binomial"),
                              log_uniform(self.dispersion_range, n), 0.0)
        z = np.column_stack([codes, dispersion, cycle, means]).astype(np.float64)
        lead_time = rng.integers(self.lead_times[0], self.lead_times[1] + 1, size=n)
        penalty = log_uniform(self.penalty_range, n)
        return {"z": z, "lead_time": lead_time.astype(np.int64), "penalty": penalty,
                "holding": np.full(n, float(self.holding))}
