"""Capped base-stock on the lost-sales env as a deployable rule: what the policy node, `cogol eval` and the demo run
beside a learned lost-sales policy.

`lost_sales_rules` simulates and tunes the literature's rules on demand matrices; this is one of them acting step by
step on the env's messages, with the interface a `Policy` offers (`step`, `act_from`, `reset`, `with_streams`,
`safe_action`, `input`, `meta`), so that it runs wherever a policy runs. The order is min(max(S - position, 0), r)
with position = on hand + in transit (the state's first channels); S and r are the rule's parameters, tuned per
instance with the true demand (`lost_sales_rules.tune_rules`, committed by `cogol reproduce lost-sales`): a
reference with more information than an agent, so its file says where its parameters come from (`info`).

Its file is a rule file (`cogol_ros.inventory.rules.save_rule` / `load_rule`: JSON with the rule's name
`lost-sales-cbs`, its parameters, env "lost_sales" and its env_kwargs).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from cogol_ros.config_json import from_json, to_json
from cogol_ros.envs import resolve_env
from cogol_ros.envs.lost_sales import capped_base_stock, read_state
from cogol_ros.envs.lost_sales_env import make_spec
from cogol_ros.inventory.agent_meta import situational_input, spec_meta

SPEC_KWARGS = ("observation", "max_order", "max_lead_time")
"""The lost-sales env_kwargs that shape what the rule sees and does (its file keeps these)."""


class LostSalesCBS:
    """Capped base-stock min(max(S - position, 0), r) per stream, no memory; parameters `level` S and `cap` r."""

    name = "lost-sales-cbs"
    param_names = ("level", "cap")
    uses_z = False

    def __init__(self, params: dict[str, Any], env_kwargs: dict[str, Any] | None = None, num_streams: int = 1,
                 z: Any = None, name: str | None = None, info: dict[str, Any] | None = None):
        _, kw = resolve_env("lost_sales", env_kwargs)  # the old spelling's model=lost_sales is dropped
        unknown = set(kw) - set(SPEC_KWARGS)
        if unknown:
            raise ValueError(f"{self.name}: its env_kwargs are among {', '.join(SPEC_KWARGS)}; got {sorted(unknown)}")
        self.params = self._parameters(dict(params))
        self.env_kwargs = kw
        self.spec = make_spec(**kw)
        self.num_streams = int(num_streams)
        if self.num_streams < 1:
            raise ValueError(f"{self.name}: num_streams must be >= 1, got {num_streams}")
        self.info = dict(info or {})
        self.algo = self.name
        self.max_order = float(self.spec.action_high[0])
        self.safe_action = self.spec.safe_action()
        self.input = situational_input(self.spec)

    def _parameters(self, params: dict[str, Any]) -> dict[str, Any]:
        """The checked parameters (what the rule file keeps)."""
        if set(params) != set(self.param_names):
            raise ValueError(f"{self.name}: parameters are level and cap, got {sorted(params)}")
        out = {k: float(params[k]) for k in self.param_names}
        if not all(np.isfinite(v) and v >= 0 for v in out.values()):
            raise ValueError(f"{self.name}: level and cap must be finite and >= 0, got {params}")
        return out

    @property
    def meta(self) -> dict[str, Any]:
        return {"algo": self.name, "rule": self.name, "params": dict(self.params),
                **spec_meta(self.spec, self.env_kwargs), "z": None, "info": self.info}

    def with_streams(self, num_streams: int) -> "LostSalesCBS":
        return type(self)(self.params, self.env_kwargs, num_streams, None, self.name, self.info)

    def reset(self, idx=None) -> None:
        """A new episode: the rule has no memory."""

    def update_belief(self, situation: Any, idx=None) -> np.ndarray:
        return np.zeros((self.num_streams, 0))

    def _check(self, what: str, x: Any, dim: int) -> np.ndarray:
        a = np.asarray(x, dtype=np.float64)
        a = a[None] if a.ndim == 1 else a
        if a.shape != (self.num_streams, dim) or not np.all(np.isfinite(a)):
            raise ValueError(f"{self.name}: {what} must be finite ({self.num_streams}, {dim}), got shape {np.shape(x)}")
        return a

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        s = self._check("state", state, self.spec.state_dim)
        self._check("situation", situation, self.spec.situation_dim)
        q = capped_base_stock(self.params["level"], read_state(s).position, self.params["cap"])
        return np.rint(np.clip(q, 0.0, self.max_order))[:, None]

    def step(self, state: Any, situation: Any, z: Any = None) -> np.ndarray:
        return self.act_from(state, situation)

    __call__ = step


class LostSalesOnlineCBS(LostSalesCBS):
    """The online KM-CBS rule (`online_cbs`) step by step: per stream a Kaplan-Meier estimate of the sales seen
    so far (never demand), and CBS re-tuned from it at the periods of its schedule. It sees what an agent sees, so
    it is the equal-information reference beside a learned policy; the same streams and schedule order the same
    as `run_online_cbs` (a test). Its parameters are `OnlineCBSConfig` fields over the defaults; L, p and h are
    each stream's state channels."""

    name = "lost-sales-online-cbs"

    def __init__(self, params: dict[str, Any], env_kwargs: dict[str, Any] | None = None, num_streams: int = 1,
                 z: Any = None, name: str | None = None, info: dict[str, Any] | None = None):
        super().__init__(params, env_kwargs, num_streams, z, name, info)
        self.reset()

    def _parameters(self, params: dict[str, Any]) -> dict[str, Any]:
        from cogol_ros.inventory.online_cbs import OnlineCBSConfig

        self.cfg = from_json(OnlineCBSConfig, params)
        self._retune_at = frozenset(self.cfg.retune_at)
        return to_json(self.cfg)

    def reset(self, idx=None) -> None:
        """A new episode on every stream: the estimate, the schedule and the generator start afresh (the batch
        rule's run is one episode of all its trajectories, so streams start together or not at all)."""
        from cogol_ros.inventory.kaplan_meier import KaplanMeier

        n = self.num_streams
        if idx is not None and len(np.unique(np.asarray(idx))) != n:
            raise ValueError(f"{self.name}: its streams share one schedule; reset them all at once")
        self.km = KaplanMeier(n, self.cfg.support)
        self.level, self.cap = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        self.tuned, self.t = np.zeros(n, dtype=bool), 0
        self.rng = np.random.default_rng(self.cfg.seed)

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        raise ValueError(f"{self.name}: keeps an estimate of the sales seen; step it once per period")

    def step(self, state: Any, situation: Any, z: Any = None) -> np.ndarray:
        from cogol_ros.inventory.online_cbs import retune_rows

        s = self._check("state", state, self.spec.state_dim)
        c = self._check("situation", situation, self.spec.situation_dim)
        st = read_state(s)
        lead, pen, hold = st.lead_time, st.penalty, st.holding
        if self.t == 0:  # the prior's CBS: a deterministic demand of initial_demand a period
            self.level[:] = np.rint((lead + 1) * self.cfg.initial_demand)
            self.cap[:] = round(self.cfg.initial_demand)
        else:  # c_t is the period just played: its sales, and whether it stocked out
            if np.any(c[:, 0] < 0):
                raise ValueError(f"{self.name}: sales must be >= 0")
            self.km.add(np.rint(c[:, 0]).astype(np.int64), c[:, 1] > 0.5)
        if self.t in self._retune_at:
            for key in sorted(set(zip(lead.tolist(), pen.tolist(), hold.tolist()))):
                rows = np.flatnonzero((lead == key[0]) & (pen == key[1]) & (hold == key[2]))
                retune_rows(self.km, rows, self.level, self.cap, self.tuned, key[0], key[2], key[1], self.cfg,
                            self.rng)
        self.t += 1
        q = capped_base_stock(self.level, st.position, self.cap)
        return np.rint(np.clip(q, 0.0, self.max_order))[:, None]

    __call__ = step


class LostSalesEstimatedCBS(LostSalesCBS):
    """The scale-free online rule (`estimated_cbs.EstimatedCBS`) step by step on the env's messages: per stream a
    forgetting estimate of demand from its sales and stock-outs, and CBS re-tuned by simulation from it. Streams
    that share (L, p, h, cycle) share one batch of the rule; its parameters are `EstimatedCBSConfig` fields over
    the defaults."""

    name = "lost-sales-estimated-cbs"

    def __init__(self, params: dict[str, Any], env_kwargs: dict[str, Any] | None = None, num_streams: int = 1,
                 z: Any = None, name: str | None = None, info: dict[str, Any] | None = None):
        super().__init__(params, env_kwargs, num_streams, z, name, info)
        self.reset()

    def _parameters(self, params: dict[str, Any]) -> dict[str, Any]:
        from cogol_ros.inventory.estimated_cbs import EstimatedCBSConfig

        self.cfg = EstimatedCBSConfig(**params)
        return self.cfg.to_dict()

    def reset(self, idx=None) -> None:
        """A new episode on every stream (the streams of a group share its schedule)."""
        if idx is not None and len(np.unique(np.asarray(idx))) != self.num_streams:
            raise ValueError(f"{self.name}: its streams share one schedule; reset them all at once")
        self.groups: dict[tuple, tuple[np.ndarray, Any]] = {}
        self.t = 0

    def act_from(self, state: Any, situation: Any, belief: Any = None, z: Any = None) -> np.ndarray:
        raise ValueError(f"{self.name}: keeps an estimate of the sales seen; step it once per period")

    def step(self, state: Any, situation: Any, z: Any = None) -> np.ndarray:
        from cogol_ros.inventory.estimated_cbs import EstimatedCBS

        s = self._check("state", state, self.spec.state_dim)
        c = self._check("situation", situation, self.spec.situation_dim)
        if np.any(c[:, 0] < 0):
            raise ValueError(f"{self.name}: sales must be >= 0")
        st = read_state(s)
        lead, pen, hold = st.lead_time, st.penalty, st.holding
        cycle = np.maximum(np.rint(c[:, 2]).astype(np.int64), 1)
        keys = list(zip(lead.tolist(), pen.tolist(), hold.tolist(), cycle.tolist()))
        if self.t == 0:
            for key in sorted(set(keys)):
                rows = np.flatnonzero([k == key for k in keys])
                cfg = type(self.cfg)(**{**self.cfg.to_dict(), "estimate": {**self.cfg.estimate, "cycle": key[3]}})
                self.groups[key] = (rows, EstimatedCBS(len(rows), key[0], key[1], key[2], cfg))
        q = np.zeros(self.num_streams)
        phase = np.rint(c[:, 3]).astype(np.int64)
        for key, (rows, rule) in self.groups.items():
            if self.t > 0:  # c_t is the period just played: its sales and whether it stocked out
                rule.observe(c[rows, 0], c[rows, 1] > 0.5, (phase[rows] - 1) % key[3])
            q[rows] = rule.order(st.position[rows], phase[rows] % key[3])
        self.t += 1
        return np.clip(q, 0.0, self.max_order)[:, None]

    __call__ = step


RULES = {LostSalesCBS.name: LostSalesCBS, LostSalesOnlineCBS.name: LostSalesOnlineCBS,
         LostSalesEstimatedCBS.name: LostSalesEstimatedCBS}
"""The lost-sales env's rules that a rule file can name (`cogol_ros.inventory.rules.make_rule` reads them)."""
