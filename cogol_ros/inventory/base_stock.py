"""Profit and fill rate of inventory policies, and the base-stock rule as a batched policy.

`evaluate_policy_inventory` and `evaluate_on_history` score any batched policy (a callable: a rule of
`cogol_ros.inventory.rules`, a `Policy`'s step; one with `reset()` is reset at the start of the episodes) per
demand pattern or on a replayed history, with the warehouse KPIs of `cogol_ros.inventory.kpi`. The classical
rules, their tuning (`rules.tune`, which also tunes the base-stock level) and the references that know the
pattern are `cogol_ros.inventory.rules`.

The base-stock rule orders each day what lifts the inventory position (on hand plus in transit) back to S;
with the env's default order-up-to action it simply acts S (`base_stock_policy`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from cogol_ros.envs.csmdp import ReplaySource
from cogol_ros.envs.inventory import (BASE_COVER, COVER_ACTIONS, FORECAST_ALPHA, Z_TRAIN, InventoryVec, action_for_target,
                                      check_z, inventory_position, max_target,
                                      order_for_target)
from cogol_ros.inventory.kpi import InventoryKPI

Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A batched policy: state (N, ds), situation (N, dc) -> actions (N, k) in the env's action units
(order-up-to targets by default, orders with `action="order_quantity"`). One with a `reset()` method
(a rule with memory, a policy with a belief) is reset at the start of the episodes."""


@dataclass(frozen=True)
class InventoryEvaluation:
    """Profit and fill rate of a policy per demand pattern (rows of z) and pooled."""

    profit: np.ndarray
    """(M,) mean episode return (total profit) per pattern."""
    fill_rate: np.ndarray
    """(M,) total sales / total demand per pattern, pooled over its episodes."""
    episode_profit: np.ndarray
    """(M, num_episodes) the return of every episode."""
    kpis: tuple[dict[str, float], ...] = ()
    """Per pattern, the warehouse KPIs of `cogol_ros.inventory.kpi` (cycle service level, on-hand, days of cover,
    the cost split; fill_rate as above, pooled over the episodes)."""

    @property
    def mean_profit(self) -> float:
        return float(self.profit.mean())


def base_stock_action(state: np.ndarray, S, lead_time: int, max_order: float) -> np.ndarray:
    """The order of base-stock: clip(S - inventory position, 0, max_order) per SKU: (N, k (1 + L)) -> (N, k).

    S is a scalar, one level per SKU (k,), or one per environment and SKU (N, k).
    """
    state = np.atleast_2d(np.asarray(state, dtype=np.float64))
    if state.shape[1] % (1 + lead_time):
        raise ValueError(f"base_stock_action: state width {state.shape[1]} is not a multiple of "
                         f"1 + lead_time = {1 + lead_time}")
    num_skus = state.shape[1] // (1 + lead_time)
    S = np.asarray(S, dtype=np.float64)
    if not np.all(np.isfinite(S)) or S.ndim > 2:
        raise ValueError(f"base_stock_action: S must be finite, a scalar, (k,) or (N, k); got {S}")
    return order_for_target(S, inventory_position(state, num_skus, lead_time), max_order)


def _env(z: np.ndarray, num_episodes: int, env_kwargs: dict) -> tuple[InventoryVec, np.ndarray]:
    z = check_z(z)
    z_rows = np.repeat(z, num_episodes, axis=0)
    return InventoryVec(num_envs=len(z_rows), z=z_rows, autoreset=False, **env_kwargs), z_rows


def _rollout(env: InventoryVec, policy: Policy, seed: int,
             sequences: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode in every environment: returns, sales and demand summed over time and SKUs, (N,) each.
    `sequences` (N, T, dc): situations replayed from a history in place of the env's demand process."""
    source = None if sequences is None else ReplaySource(sequences, end="hold")
    obs, _ = env.reset(seed=seed, options={"situation_source": source})
    if callable(getattr(policy, "reset", None)):
        policy.reset()
    ret = np.zeros(env.num_envs)
    sales = np.zeros(env.num_envs)
    demand = np.zeros(env.num_envs)
    kpi = InventoryKPI(env.num_envs, env.num_skus)
    for _ in range(env.episode_length):
        obs, reward, _, _, info = env.step(policy(obs["state"], obs["situation"]))
        ret += reward
        sales += info["sales"].sum(-1)
        demand += info["demand"].sum(-1)
        kpi.add(info, obs["state"][:, :env.num_skus])
    return ret, sales, demand, kpi


def _history_env(sequences, env_kwargs: dict) -> tuple[InventoryVec, np.ndarray]:
    """An env per recorded sequence (N, T, dc); its z only names the process the replay replaces."""
    seqs = np.asarray(sequences, dtype=np.float64)
    env = InventoryVec(num_envs=max(len(seqs), 1), z=np.array(Z_TRAIN[0]), autoreset=False, **env_kwargs)
    if seqs.ndim != 3 or len(seqs) == 0 or seqs.shape[2] != len(env.spec_.situation_names):
        raise ValueError(f"demand history: expected (N, T, {len(env.spec_.situation_names)}) sequences "
                         f"({', '.join(env.spec_.situation_names)}), got shape {seqs.shape}")
    if seqs.shape[1] < env.episode_length:
        raise ValueError(f"demand history: sequences of {seqs.shape[1]} days are shorter than an episode "
                         f"({env.episode_length} days)")
    if not np.all(np.isfinite(seqs)):
        raise ValueError("demand history: contains NaN or Inf")
    return env, seqs


def _summarise(ret, sales, demand, kpi: InventoryKPI, num_patterns: int) -> InventoryEvaluation:
    ret, sales, demand = (np.reshape(a, (num_patterns, -1)) for a in (ret, sales, demand))
    total_sales, total_demand = sales.sum(-1), demand.sum(-1)
    fill = np.divide(total_sales, total_demand, out=np.ones(num_patterns), where=total_demand > 0)
    per_stream = {k: np.reshape(v, (num_patterns, -1)) for k, v in kpi.per_stream().items()}
    kpis = tuple({**{k: float(v[m].mean()) for k, v in per_stream.items()}, "fill_rate": float(fill[m])}
                 for m in range(num_patterns))
    return InventoryEvaluation(profit=ret.mean(-1), fill_rate=fill, episode_profit=ret, kpis=kpis)


def evaluate_policy_inventory(policy: Policy, z, *, num_episodes: int = 32, seed: int = 0,
                              **env_kwargs) -> InventoryEvaluation:
    """Mean profit and fill rate of `policy` on each demand pattern (z (5,) or (M, 5)).

    env_kwargs go to InventoryVec (num_skus, lead_time, max_order, config, episode_length).
    """
    if num_episodes < 1:
        raise ValueError(f"evaluate_policy_inventory: num_episodes must be >= 1, got {num_episodes}")
    z = check_z(z)
    env, _ = _env(z, num_episodes, env_kwargs)
    return _summarise(*_rollout(env, policy, seed), len(z))


def base_stock_policy(S, lead_time: int, max_order: float, action: str = "order_up_to",
                      forecast_alpha: float = FORECAST_ALPHA, base_cover: float = BASE_COVER) -> Policy:
    """The base-stock rule at level S as a `Policy` for an env whose action is `action`: the target S
    (clipped to the action range), the order `base_stock_action`, or S in days of the env's forecast
    (the cover actions, within their bounds: `action_for_target`)."""
    if action == "order_quantity":
        return lambda state, situation: base_stock_action(state, S, lead_time, max_order)
    if action in COVER_ACTIONS:
        def cover(state, situation):
            state = np.atleast_2d(np.asarray(state, dtype=np.float64))
            k = state.shape[1] // (2 + lead_time)
            target = np.broadcast_to(np.asarray(S, dtype=np.float64), (len(state), k))
            return action_for_target(target, state, situation, k, lead_time, max_order, action, forecast_alpha,
                                     base_cover)
        return cover
    top = max_target(lead_time, max_order)

    def act(state, situation):
        n, width = np.shape(np.atleast_2d(state))
        return np.clip(np.broadcast_to(np.asarray(S, dtype=np.float64), (n, width // (1 + lead_time))), 0.0, top)
    return act


def evaluate_on_history(policy: Policy, sequences, *, seed: int = 0, **env_kwargs) -> InventoryEvaluation:
    """Profit and fill rate of `policy` with the demand of a recorded history (N, T, dc) replayed, one
    episode per sequence, as one pattern. Demand does not depend on the orders, so replay is exact."""
    env, seqs = _history_env(sequences, env_kwargs)
    return _summarise(*_rollout(env, policy, seed, seqs), 1)


KPI_TABLE = (("profit", "profit"), ("fill_rate", "fill"), ("cycle_service_level", "CSL"), ("mean_on_hand", "on-hand"),
             ("days_of_cover", "cover d"), ("revenue", "revenue"), ("ordering_cost", "ordering"),
             ("holding_cost", "holding"), ("goodwill_cost", "goodwill"))
"""The columns of `cogol eval`'s inventory table: (KPI, header)."""


def kpi_evaluation(policy, z_rows, episodes: int, seed: int, env_kwargs: dict) -> tuple[dict, str]:
    """`cogol eval` of a checkpoint or rule on inventory (its adapter's `evaluation`): per demand pattern the
    warehouse KPIs (`cogol_ros.inventory.kpi`), as a result dict and a table."""
    from cogol_ros.inventory.kpi import KPI_NAMES

    streams = policy.with_streams(len(z_rows) * episodes)  # one stream per (pattern, episode)
    ev = evaluate_policy_inventory(streams, z_rows, num_episodes=episodes, seed=seed, **env_kwargs)
    lines = [f"{'pattern':>22}" + "".join(f"{short:>10}" for _, short in KPI_TABLE)]
    for z, k in zip(z_rows, ev.kpis):
        lines.append(f"{','.join(f'{v:g}' for v in z):>22}" + "".join(
            f"{k[h]:10.3f}" if h in ("fill_rate", "cycle_service_level") else f"{k[h]:10.1f}" for h, _ in KPI_TABLE))
    result = {"env": "inventory", "algo": policy.algo, "seed": seed, "episodes": episodes, "kpi_names": list(KPI_NAMES),
              "per_z": [{"z": np.asarray(z).tolist(), "kpis": k, "episode_profit": ev.episode_profit[i].tolist()}
                        for i, (z, k) in enumerate(zip(z_rows, ev.kpis))]}
    return result, "\n".join(lines)
