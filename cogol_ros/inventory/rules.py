"""Classical inventory rules, batched numpy, usable wherever a learned `Policy` is.

Every rule sets an order-up-to target per SKU (inventory position after ordering, units) from what an
agent sees, and acts in the env's action units: the target itself (`action="order_up_to"`, the env's
default), the order clip(target - position, 0, max_order) (`action="order_quantity"`) or the target in
days of the env's forecast (`action="days_of_cover"`, capped at the action's top) or its factor on the
base cover (`action="cover_factor"`, within [-ln 2, ln 2]): `action_for_target`. The rules that
a team would deploy see (s, c) only and are tuned on the training patterns' demand, never told z:

| rule                   | target S_t per SKU                                          | parameters                   |
|------------------------|-------------------------------------------------------------|------------------------------|
| `base-stock-tuned`     | S (one level)                                               | S                            |
| `capped-base-stock`    | min(S, position + cap): the order is at most `cap`          | S, cap                       |
| `ewma-order-up-to`     | theta (L + 1) f_t, f_t = EWMA of the observed daily demand  | alpha, theta                 |
| `seasonal-order-up-to` | theta (d_t + sum_h=1..L F_t+h), F Holt-Winters (trend,      | alpha, beta, gamma, theta,   |
|                        | multiplicative season of `period` days on the calendar)     | period                       |

and the references that know the pattern (upper references, not competitors):

| rule                   | target                                                      | tuned                        |
|------------------------|-------------------------------------------------------------|------------------------------|
| `best-constant-level`  | S                                                           | per pattern                  |
| `forecast-told-z`      | factor (d_t + sum_h=1..L E[d_t+h given c_t, z])             | factor, per pattern          |

The protection period is the L + 1 days t .. t + L that the position after ordering covers (today's
demand d_t is in c_t, so it is known). Memory (the EWMA, the Holt-Winters level, trend and seasonal
factors) is per stream and starts afresh at `reset` (each episode): a rule learns nothing across
episodes, as a deployed agent's belief does not. Parameters are scalars or one value per stream (n,),
which is how tuning scores many candidates in one batch.

The interface is the one `Policy` offers: `step(state, situation, z=None)` once per control step (it
updates the memory with c_t), `act_from` the same action without committing the memory update,
`reset(idx)`, `with_streams(n)`, `safe_action`, `input` (an `AgentInput`: (s, c), or (s, c, z) for
the rule told z, which no node can run) and `meta`. A rule file is JSON (`save_rule`, `load_rule`):
the rule's name, parameters, env and env_kwargs (and z for the rule told z).

Tuning (`tune`) maximises the mean profit over demand sequences, all candidates on the same
sequences and initial stock (common random numbers), by a coordinate-wise grid that zooms in on the
best point. It is given demand sequences, not z: `demand_paths(z_rows)` generates them from the env's
process (what the agents train on), a user's history is used as it is.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.learn.agent_input import AgentInput
from cogol_ros.envs import resolve_env
from cogol_ros.envs.csmdp import ReplaySource, SituationSource
from cogol_ros.envs.inventory import (BASE_COVER, DAYS_PER_YEAR, FORECAST_ALPHA, MAX_ORDER, DemandProcess,
                                      InventoryVec, action_for_target, calendar_day, check_z, inventory_position,
                                      make_spec, max_target, seasonal_mean, stationary_variance)

SPEC_KWARGS = ("num_skus", "lead_time", "max_order", "action", "forecast_alpha", "base_cover")
"""The env_kwargs that shape what a rule sees and does (its file keeps these)."""
FILE_FORMAT = "cogol-rule"
FILE_VERSION = 1
MIN_LEVEL = 1e-3
"""Holt-Winters level floor (units/day) in the seasonal ratio d / level."""


class Rule:
    """A classical rule with per-stream memory; subclasses define `_update` and `_target`."""

    name: str = ""
    param_names: tuple[str, ...] = ()
    uses_z: bool = False
    """Told the pattern z (a reference): its input has z, so no node can run it."""

    def __init__(self, params: dict[str, Any], env_kwargs: dict[str, Any] | None = None, num_streams: int = 1,
                 z: Any = None, name: str | None = None, info: dict[str, Any] | None = None):
        self.name = name or self.name
        missing = set(self.param_names) - set(params)
        extra = set(params) - set(self.param_names)
        if missing or extra:
            raise ValueError(f"{self.name}: parameters are {', '.join(self.param_names)}; "
                             f"missing {sorted(missing)}, unknown {sorted(extra)}")
        self.env_kwargs = dict(env_kwargs or {})
        unknown = set(self.env_kwargs) - set(SPEC_KWARGS)
        if unknown:
            raise ValueError(f"{self.name}: a rule's env_kwargs are among {', '.join(SPEC_KWARGS)}; "
                             f"got {sorted(unknown)}")
        self.spec = make_spec(**self.env_kwargs)
        self.num_skus = self.spec.action_dim
        self.lead_time = sum(n.startswith("pipeline_0_") for n in self.spec.state_names)
        self.max_order = float(self.env_kwargs.get("max_order", MAX_ORDER))
        self.action = self.env_kwargs.get("action", "order_up_to")
        self.forecast_alpha = float(self.env_kwargs.get("forecast_alpha", FORECAST_ALPHA))
        self.base_cover = float(self.env_kwargs.get("base_cover", BASE_COVER))
        self.num_streams = int(num_streams)
        if self.num_streams < 1:
            raise ValueError(f"{self.name}: num_streams must be >= 1, got {num_streams}")
        self.params = {k: self._check_param(k, params[k]) for k in self.param_names}
        self.z = None if z is None or not self.uses_z else self._check_z(z)
        self.info = dict(info or {})
        """Where the parameters come from (tuning set, profit): saved in the rule file, never read to act."""
        self.algo = self.name
        self.safe_action = self.spec.safe_action()
        self.input = AgentInput.build("oracle" if self.uses_z else "situational", self.spec.state_names,
                                      self.spec.situation_names, self.spec.z_names)
        """The parts the rule acts on, (s, c) or (s, c, z): those of Situational RL's and the oracle's input."""
        self.memory = self._fresh(self.num_streams)

    # -- parameters and inputs ----------------------------------------------------------------------
    def _check_param(self, name: str, value: Any) -> np.ndarray | float:
        v = np.asarray(value, dtype=np.float64)
        if v.ndim > 1 or (v.ndim == 1 and len(v) != self.num_streams) or not np.all(np.isfinite(v)):
            raise ValueError(f"{self.name}: parameter {name} must be a finite scalar or one value per stream "
                             f"({self.num_streams}), got {value!r}")
        return float(v) if v.ndim == 0 else v

    def _p(self, name: str) -> np.ndarray | float:
        """A parameter broadcastable against (n, k)."""
        v = self.params[name]
        return v[:, None] if isinstance(v, np.ndarray) else v

    def _check_z(self, z: Any) -> np.ndarray:
        z = check_z(z)
        if len(z) == 1:
            z = np.repeat(z, self.num_streams, axis=0)
        if len(z) != self.num_streams:
            raise ValueError(f"{self.name}: z for {self.num_streams} streams, got {len(z)} rows")
        return z

    def _check(self, what: str, x: Any, dim: int) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        if a.ndim == 1:
            a = a[None]
        if a.shape != (self.num_streams, dim) or not np.all(np.isfinite(a)):
            raise ValueError(f"{self.name}: {what} must be finite ({self.num_streams}, {dim}), got shape {np.shape(x)}")
        return a

    @property
    def meta(self) -> dict[str, Any]:
        """What a policy file's header says of a Policy: env, names, bounds; and the rule's parameters."""
        from cogol_ros.inventory.agent_meta import spec_meta

        return {"algo": self.name, "rule": self.name, "params": _jsonable(self.params),
                **spec_meta(self.spec, self.env_kwargs),
                "z": None if self.z is None else _jsonable(self.z[:1] if np.all(self.z == self.z[0]) else self.z),
                "info": self.info}

    # -- the Policy interface -----------------------------------------------------------------------
    def with_streams(self, num_streams: int) -> "Rule":
        """The same rule (scalar parameters) with `num_streams` fresh streams."""
        if any(isinstance(v, np.ndarray) for v in self.params.values()):
            raise ValueError(f"{self.name}: per-stream parameters cannot be re-batched")
        z = None if self.z is None else self.z[:1] if np.all(self.z == self.z[0]) else self.z
        return type(self)(self.params, self.env_kwargs, num_streams, z, self.name, self.info)

    def reset(self, idx: np.ndarray | None = None) -> None:
        """A new episode on streams `idx` (all by default): the memory forgets."""
        idx = np.arange(self.num_streams) if idx is None else np.asarray(idx)
        fresh = self._fresh(len(idx))
        for k, v in fresh.items():
            self.memory[k][idx] = v

    def update_belief(self, situation: Any, idx=None) -> np.ndarray:
        """Feed c_t (commit the memory update); the rule has no belief vector: (n, 0)."""
        c = self._check("situation", situation, self.spec.situation_dim)
        self.memory = self._update(self.memory, c)
        return np.zeros((len(c), 0))

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        """The action for (s_t, c_t) with the memory updated by c_t, without committing the update."""
        s = self._check("state", state, self.spec.state_dim)
        c = self._check("situation", situation, self.spec.situation_dim)
        return self._act(s, c, self._update(self.memory, c), z)

    def step(self, state: Any, situation: Any, z: Any = None) -> np.ndarray:
        """One control step of all streams: memory update with c_t, then the action (n, action_dim)."""
        s = self._check("state", state, self.spec.state_dim)
        c = self._check("situation", situation, self.spec.situation_dim)
        self.memory = self._update(self.memory, c)
        return self._act(s, c, self.memory, z)

    __call__ = step

    def _act(self, s: np.ndarray, c: np.ndarray, memory: dict, z: Any) -> np.ndarray:
        if self.uses_z:
            z = self.z if z is None else self._check_z(z)
            if z is None:
                raise ValueError(f"{self.name}: is told z; give it at construction or to step()")
        return action_for_target(self._target(s, c, memory, z), s, c, self.num_skus, self.lead_time, self.max_order,
                                 self.action, self.forecast_alpha, self.base_cover)

    # -- what a rule is ------------------------------------------------------------------------------
    def _fresh(self, n: int) -> dict[str, np.ndarray]:
        return {}

    def _update(self, memory: dict, c: np.ndarray) -> dict:
        return memory

    def _target(self, s: np.ndarray, c: np.ndarray, memory: dict, z: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError

    def _demand(self, c: np.ndarray) -> np.ndarray:
        return np.maximum(c[:, :self.num_skus], 0.0)


class BaseStock(Rule):
    """Order up to a constant level S: `base-stock-tuned` (tuned on the training patterns) or
    `best-constant-level` (tuned on one pattern: knows it)."""

    name = "base-stock-tuned"
    param_names = ("S",)

    def _target(self, s, c, memory, z):
        return np.broadcast_to(self._p("S"), (len(s), self.num_skus)).astype(np.float64)


class CappedBaseStock(Rule):
    """Order up to S, at most `cap` units a day per SKU (the capped base-stock of lost-sales practice)."""

    name = "capped-base-stock"
    param_names = ("S", "cap")

    def _target(self, s, c, memory, z):
        position = inventory_position(s, self.num_skus, self.lead_time)
        return np.minimum(self._p("S"), position + np.maximum(self._p("cap"), 0.0))


class EWMAOrderUpTo(Rule):
    """Order up to theta (L + 1) f_t, f_t the exponentially weighted mean of the demand seen so far this
    episode (f_1 = d_1, then f_t = alpha d_t + (1 - alpha) f_t-1)."""

    name = "ewma-order-up-to"
    param_names = ("alpha", "theta")

    def _fresh(self, n):
        return {"f": np.zeros((n, self.num_skus)), "seen": np.zeros((n, 1), dtype=bool)}

    def _update(self, memory, c):
        d, a = self._demand(c), np.clip(self._p("alpha"), 0.0, 1.0)
        f = np.where(memory["seen"], a * d + (1 - a) * memory["f"], d)
        return {"f": f, "seen": np.ones_like(memory["seen"])}

    def _target(self, s, c, memory, z):
        return self._p("theta") * (self.lead_time + 1) * memory["f"]


class SeasonalOrderUpTo(Rule):
    """Order up to theta (d_t + sum_h=1..L F_t+h): Holt-Winters with an additive trend and multiplicative
    seasonal factors over `period` days of the calendar in c (period 1: no season). Started at the first
    demand of an episode (level d_1, trend 0, factors 1)."""

    name = "seasonal-order-up-to"
    param_names = ("alpha", "beta", "gamma", "theta", "period")
    MAX_PERIOD = 28

    def _check_param(self, name, value):
        v = super()._check_param(name, value)
        if name == "period":
            p = np.asarray(v)
            if np.any(p != np.rint(p)) or np.any(p < 1) or np.any(p > self.MAX_PERIOD) \
                    or np.any(DAYS_PER_YEAR % np.rint(p).astype(int)):
                raise ValueError(f"{self.name}: period must be a whole number of days <= {self.MAX_PERIOD} that "
                                 f"divides {DAYS_PER_YEAR}, got {value!r}")
        return v

    def _fresh(self, n):
        k = self.num_skus
        return {"level": np.zeros((n, k)), "trend": np.zeros((n, k)), "season": np.ones((n, k, self.MAX_PERIOD)),
                "seen": np.zeros((n, 1), dtype=bool)}

    def _slot(self, day: np.ndarray) -> np.ndarray:
        """Each stream's seasonal slot (n, 1) of a calendar day (n,)."""
        period = np.broadcast_to(np.asarray(self.params["period"]), (len(day),)).astype(np.int64)
        return (day % period)[:, None]

    def _update(self, memory, c):
        d = self._demand(c)
        a, b, g = (np.clip(self._p(k), 0.0, 1.0) for k in ("alpha", "beta", "gamma"))
        slot = self._slot(calendar_day(c))
        season = memory["season"].copy()
        factor = np.take_along_axis(season, slot[:, :, None].repeat(self.num_skus, 1), axis=2)[..., 0]
        prev_level, prev_trend = memory["level"], memory["trend"]
        level = a * d / factor + (1 - a) * (prev_level + prev_trend)
        level = np.maximum(level, MIN_LEVEL)
        trend = b * (level - prev_level) + (1 - b) * prev_trend
        new_factor = g * d / level + (1 - g) * factor
        seen = memory["seen"]
        level, trend = np.where(seen, level, np.maximum(d, MIN_LEVEL)), np.where(seen, trend, 0.0)
        new_factor = np.where(seen, new_factor, 1.0)
        np.put_along_axis(season, slot[:, :, None].repeat(self.num_skus, 1), new_factor[..., None], axis=2)
        return {"level": level, "trend": trend, "season": season, "seen": np.ones_like(seen)}

    def _target(self, s, c, memory, z):
        day = calendar_day(c)
        total = self._demand(c).copy()
        for h in range(1, self.lead_time + 1):
            slot = self._slot((day + h) % DAYS_PER_YEAR)
            factor = np.take_along_axis(memory["season"], slot[:, :, None].repeat(self.num_skus, 1), axis=2)[..., 0]
            total += np.maximum((memory["level"] + h * memory["trend"]) * factor, 0.0)
        return self._p("theta") * total


class ForecastToldZ(Rule):
    """Told z: order up to factor (d_t + sum_h=1..L E[d_t+h | c_t, z]), the conditional mean of the
    log-AR(1) demand: E[d_t+h | x_t] = m_t+h exp(rho^h x_t - v rho^2h / 2). The practical upper reference."""

    name = "forecast-told-z"
    param_names = ("factor",)
    uses_z = True

    def _target(self, s, c, memory, z):
        process = DemandProcess(self.num_skus)
        x = process.deviation(c, z)
        rho, v = z[:, 3:4], stationary_variance(z)[:, None]
        day = calendar_day(c)
        total = self._demand(c).copy()
        for h in range(1, self.lead_time + 1):
            m = seasonal_mean(z, (day + h) % DAYS_PER_YEAR)[:, None]
            total += m * np.exp(rho ** h * x - 0.5 * v * rho ** (2 * h))
        return self._p("factor") * total


RULES: dict[str, type[Rule]] = {
    "base-stock-tuned": BaseStock,
    "capped-base-stock": CappedBaseStock,
    "ewma-order-up-to": EWMAOrderUpTo,
    "seasonal-order-up-to": SeasonalOrderUpTo,
    "best-constant-level": BaseStock,
    "forecast-told-z": ForecastToldZ,
}
"""Rule name -> class; `best-constant-level` is the constant level tuned per pattern."""
DEPLOYABLE = ("base-stock-tuned", "capped-base-stock", "ewma-order-up-to", "seasonal-order-up-to")
"""Tuned on the training patterns with the agents' information (no z)."""
REFERENCES = ("best-constant-level", "forecast-told-z")
"""Tuned per pattern (they know it): upper references."""


def make_rule(name: str, params: dict[str, Any], env_kwargs: dict[str, Any] | None = None, num_streams: int = 1,
              z: Any = None, info: dict[str, Any] | None = None) -> Rule:
    """The rule `name` of RULES (or of the lost-sales env's, `lost_sales_policy.RULES`) with these parameters."""
    from cogol_ros.inventory import lost_sales_policy

    known = {**RULES, **lost_sales_policy.RULES}
    if name not in known:
        raise ValueError(f"unknown rule {name!r}; choose one of {', '.join(known)}")
    return known[name](params, env_kwargs, num_streams, z, name, info)


# -- rule files --------------------------------------------------------------------------------------
def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def save_rule(rule: Rule, path: str | Path) -> Path:
    """A rule file: JSON with the rule's name, parameters, env, env_kwargs (and z for a rule told z)."""
    m = rule.meta
    doc = {"format": FILE_FORMAT, "version": FILE_VERSION, "rule": rule.name, "params": m["params"],
           "env": m["env"], "env_kwargs": m["env_kwargs"], "z": m["z"], "info": _jsonable(rule.info)}
    path = Path(path)
    path.write_text(json.dumps(doc, indent=1))
    return path


RULE_ENVS = ("inventory", "lost_sales")
"""The envs a rule file is for: the seasonal warehouse's rules (`RULES`) and the lost-sales ones."""


def load_rule(path: str | Path, num_streams: int = 1) -> Rule:
    """The rule of a rule file, with `num_streams` streams."""
    try:
        doc = json.loads(Path(path).read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a rule file (JSON): {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FILE_FORMAT:
        raise ValueError(f"{path}: not a rule file (format {FILE_FORMAT!r})")
    if doc.get("version") != FILE_VERSION or doc.get("env") not in RULE_ENVS:
        raise ValueError(f"{path}: rule file version {doc.get('version')} for env {doc.get('env')!r}; "
                         f"this reads version {FILE_VERSION} for {' or '.join(RULE_ENVS)}")
    env, env_kwargs = resolve_env(doc["env"], doc.get("env_kwargs"))  # a file of before: env inventory, model=lost_sales
    try:
        rule = make_rule(doc["rule"], doc["params"], env_kwargs, num_streams, doc.get("z"), doc.get("info"))
    except KeyError as e:
        raise ValueError(f"{path}: rule file lacks {e}") from None
    if rule.meta["env"] != env:
        raise ValueError(f"{path}: rule {rule.name!r} acts on the {rule.meta['env']} env, but the file says {env}")
    return rule


# -- tuning --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DemandPaths:
    """Demand sequences and the initial stock of the episodes a rule is scored on."""

    sequences: np.ndarray
    """(M, T, dc) situations, replayed."""
    initial_states: np.ndarray
    """(M, ds) s_1 of each episode."""
    z: np.ndarray | None = None
    """(M, 5) the pattern of each path, given only to a rule told z."""


def demand_paths(z_rows: Any, episodes: int, seed: int, **env_kwargs) -> DemandPaths:
    """`episodes` paths per pattern (rows of z), drawn by the env itself (demand and initial stock)."""
    z = np.repeat(check_z(z_rows), episodes, axis=0)
    env = InventoryVec(num_envs=len(z), z=z, autoreset=False, **env_kwargs)
    obs, _ = env.reset(seed=seed)
    seqs = np.empty((len(z), env.episode_length, env.spec_.situation_dim))
    seqs[:, 0] = obs["situation"]
    action = np.zeros((len(z), env.spec_.action_dim))
    for t in range(1, env.episode_length):
        seqs[:, t] = env.step(action)[0]["situation"]
    return DemandPaths(seqs, obs["state"], z)


def history_paths(sequences: Any, seed: int, **env_kwargs) -> DemandPaths:
    """Paths of a recorded demand history (N, T, dc): the sequences, with initial stock drawn by `seed`."""
    seqs = np.asarray(sequences, dtype=np.float64)
    spec = make_spec(**{k: v for k, v in env_kwargs.items() if k in SPEC_KWARGS})
    if seqs.ndim != 3 or len(seqs) == 0 or seqs.shape[2] != spec.situation_dim or not np.all(np.isfinite(seqs)):
        raise ValueError(f"demand history: expected finite (N, T, {spec.situation_dim}) sequences, got {seqs.shape}")
    env = InventoryVec(num_envs=len(seqs), autoreset=False, **env_kwargs)
    if seqs.shape[1] < env.episode_length:
        raise ValueError(f"demand history: {seqs.shape[1]} days is shorter than an episode ({env.episode_length})")
    obs, _ = env.reset(seed=seed, options={"situation_source": ReplaySource(seqs, end="hold")})
    return DemandPaths(seqs, obs["state"])


class _Tiled(SituationSource):
    """Environment i replays path i mod M: C candidates x M paths from one copy of the paths."""

    def __init__(self, sequences: np.ndarray):
        self.sequences = sequences

    def situations(self, idx, t):
        m, length = self.sequences.shape[:2]
        return self.sequences[np.asarray(idx) % m, np.minimum(np.asarray(t), length - 1)]


def score(name: str, candidates: dict[str, np.ndarray], paths: DemandPaths, env_kwargs: dict | None = None,
          max_rows: int = 32_768) -> np.ndarray:
    """Mean profit (C,) of each candidate parameter set (C values per parameter) on the same paths."""
    env_kwargs = dict(env_kwargs or {})
    spec_kwargs = {k: v for k, v in env_kwargs.items() if k in SPEC_KWARGS}
    num = len(next(iter(candidates.values())))
    m = len(paths.sequences)
    per_batch = max(1, max_rows // m)
    out = np.empty(num)
    for start in range(0, num, per_batch):
        sl = slice(start, min(start + per_batch, num))
        c = sl.stop - sl.start
        params = {k: np.repeat(np.asarray(v, dtype=np.float64)[sl], m) for k, v in candidates.items()}
        z = None if paths.z is None or not RULES[name].uses_z else np.tile(paths.z, (c, 1))
        rule = make_rule(name, params, spec_kwargs, c * m, z)
        env = InventoryVec(num_envs=c * m, autoreset=False, **env_kwargs)
        obs, _ = env.reset(seed=0, options={"situation_source": _Tiled(paths.sequences),
                                            "initial_state": np.tile(paths.initial_states, (c, 1))})
        ret = np.zeros(c * m)
        for _ in range(env.episode_length):
            obs, reward, *_ = env.step(rule.step(obs["state"], obs["situation"]))
            ret += reward
        out[sl] = ret.reshape(c, m).mean(1)
    return out


def search_space(name: str, **env_kwargs) -> dict[str, tuple]:
    """The ranges tuning searches, fixed from the env spec: levels in [0, (L + 1) max_order], caps in
    [0, max_order], smoothing weights in [0, 1], safety factors in [0.5, 3]; periods a choice."""
    spec_kwargs = {k: v for k, v in env_kwargs.items() if k in SPEC_KWARGS}
    lead, cap = int(spec_kwargs.get("lead_time", 2)), float(spec_kwargs.get("max_order", 100.0))
    level = ("range", 0.0, max_target(lead, cap))
    factor = ("range", 0.5, 3.0)
    weight = ("range", 0.0, 1.0)
    return {
        "base-stock-tuned": {"S": level},
        "best-constant-level": {"S": level},
        "capped-base-stock": {"S": level, "cap": ("range", 0.0, cap)},
        "ewma-order-up-to": {"alpha": ("range", 0.01, 1.0), "theta": factor},
        "seasonal-order-up-to": {"alpha": ("range", 0.01, 1.0), "beta": ("range", 0.0, 0.3), "gamma": weight,
                                 "theta": factor, "period": ("choice", 1.0, 7.0, 14.0, 28.0)},
        "forecast-told-z": {"factor": factor},
    }[name]


@dataclass(frozen=True)
class RuleSearch:
    """How tuning searches: per round and parameter, a grid over the current interval (all points in one
    batch), then the interval shrinks to the grid cells beside the best point."""

    grid_points: int = 17
    rounds: int = 4

    def __post_init__(self):
        if self.grid_points < 3 or self.rounds < 1:
            raise ValueError(f"RuleSearch: grid_points >= 3 and rounds >= 1, got {self.grid_points}, {self.rounds}")


def tune(name: str, paths: DemandPaths, env_kwargs: dict | None = None, search: RuleSearch | None = None,
         info: dict[str, Any] | None = None) -> Rule:
    """The parameters of rule `name` of the best mean profit on `paths` (coordinate-wise zooming grid).
    The rule acts on (s, c) of the paths (and z only for `forecast-told-z`)."""
    search = search or RuleSearch()
    env_kwargs = dict(env_kwargs or {})
    z = None
    if RULES[name].uses_z:
        if paths.z is None or not np.all(paths.z == paths.z[0]):
            raise ValueError(f"{name}: is tuned per pattern; the paths must come from one pattern z")
        z = paths.z[:1]
    space = search_space(name, **env_kwargs)
    intervals = {k: (v[1], v[2]) for k, v in space.items() if v[0] == "range"}
    best = {k: (0.5 * (v[1] + v[2]) if v[0] == "range" else v[1]) for k, v in space.items()}
    if "theta" in best:
        best["theta"] = 1.0
    if "factor" in best:
        best["factor"] = 1.0
    best_profit = -np.inf
    for _ in range(search.rounds):
        for k, v in space.items():
            if v[0] == "choice":
                values = np.asarray(v[1:], dtype=np.float64)
            else:
                lo, hi = intervals[k]
                values = np.linspace(lo, hi, search.grid_points)
            cand = {p: (values if p == k else np.full(len(values), best[p])) for p in space}
            profit = score(name, cand, paths, env_kwargs)
            i = int(np.argmax(profit))
            if profit[i] >= best_profit:
                best[k], best_profit = float(values[i]), float(profit[i])
            if v[0] == "range":
                step = values[1] - values[0]
                intervals[k] = (max(v[1], best[k] - step), min(v[2], best[k] + step))
    spec_kwargs = {k: v for k, v in env_kwargs.items() if k in SPEC_KWARGS}
    return make_rule(name, best, spec_kwargs, 1, z,
                     {**(info or {}), "tuning_profit": best_profit, "tuning_paths": len(paths.sequences)})
