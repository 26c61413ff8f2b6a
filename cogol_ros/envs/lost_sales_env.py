"""The standard lost-sales problem as a CS-MDP env: `make_vec("lost_sales", ...)` (gym id `cogol/LostSales-v0`).

The plant is `cogol_ros.envs.lost_sales.LostSalesBatch` (its docstring has the period's timing); this module
gives it the gymnasium/CS-MDP face the trainer, evaluation and nodes use. The order is placed before the
period's demand is known, so what the agent sees of demand at decision t is the previous period's: its demand
(`observation="demand"`), or what a warehouse records, its sales and whether it stocked out
(`observation="censored"`; true demand stays in `info["demand"]`). L, p and h are known (state channels); the
demand process z is not.

| space       | channels                                                          | notes                              |
|-------------|-------------------------------------------------------------------|------------------------------------|
| state s     | onhand, in_transit_1 .. in_transit_{Lmax-1}, lead_time, penalty,  | units; in_transit_j arrives in j   |
|             | holding                                                           | periods (zeros past L - 1)         |
| situation c | demand (or sales, stockout), cycle_length, cycle_position         | last period's; the cycle is known  |
| action a    | order in [0, max_order]                                           | rounded to a whole unit            |
| z           | family (0 Poisson, 1 geometric, 2 negative binomial), dispersion, | `DemandModel`; means past the      |
|             | cycle, mean_0 .. mean_6                                           | cycle are ignored                  |

With `problems` (a `ProblemDistribution` or its dict), every environment draws its own problem at each
(auto)reset: L, p, h (the state channels say which) and, in the "train" z set, z; without it all share `lead_time`, `lost_sales_penalty`
and `holding_cost`, and z comes from the z set or the "z" option. The spec then has a "train" z set: a fixed
sample of the distribution's demand processes (a description of it; the env draws fresh ones). Censored
situations have no process without an agent; `recorder="base_stock"` makes offline sequences (`data.generate`)
the sales recorded under a newsvendor base-stock rule (`recording_levels`).

Reward: minus the period's cost h x on hand + p x lost; `info` has the demand, sales, lost units, stock-out
flags, the units arrived and ordered, the end-of-period on hand, cost, profit (p x sales - h x on hand) and its
money terms (`period_terms`). Episodes start cold (no
stock, nothing in transit) with the situation of a period with nothing on hand (no demand seen / no sales and a
stock-out). A `SituationSource` gives the *demand* of period t (first channel), e.g. a replayed history.
"""
from __future__ import annotations

import numpy as np

from cogol_ros.envs.adapters import KPI, EnvAdapter, Monitor, StepTopic
from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess
from cogol_ros.envs.demand_families import FAMILIES, MAX_CYCLE, DemandModel
from cogol_ros.envs.lost_sales import MAX_LEAD_TIME, LostSalesBatch, capped_base_stock
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.envs.warehouse_message import WAREHOUSE_TERMS, warehouse_names

OBSERVATIONS = ("demand", "censored")
EPISODE_LENGTH = 2000
"""The longest cold-start horizon of the online-learning protocol."""
MAX_ORDER = 60
Z_NAMES = ("family", "dispersion", "cycle") + tuple(f"mean_{i}" for i in range(MAX_CYCLE))


def z_of(model: DemandModel) -> tuple[float, ...]:
    """A `DemandModel` as a z row."""
    means = model.means + (model.means[-1],) * (MAX_CYCLE - model.cycle)
    return (float(FAMILIES.index(model.family)), float(model.dispersion or 0.0), float(model.cycle)) + means


def model_of(z) -> DemandModel:
    """A z row as a `DemandModel` (ValueError for a row that is none)."""
    z = np.asarray(z, dtype=np.float64).ravel()
    if z.shape != (len(Z_NAMES),) or not np.all(np.isfinite(z)):
        raise ValueError(f"lost sales: z must be {len(Z_NAMES)} finite values ({', '.join(Z_NAMES)}), got {z.shape}")
    family, cycle = int(z[0]), int(z[2])
    if z[0] != family or not 0 <= family < len(FAMILIES) or z[2] != cycle or not 1 <= cycle <= MAX_CYCLE:
        raise ValueError(f"lost sales: z's family must be 0..{len(FAMILIES) - 1} and its cycle 1..{MAX_CYCLE}, "
                         f"got {z[0]}, {z[2]}")
    name = FAMILIES[family]
    return DemandModel(name, tuple(z[3:3 + cycle]), z[1] if name == "negative_binomial" else None)


def draw(z: np.ndarray, phase: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One period's demand for each z row (N, len(Z_NAMES)) at its cycle position `phase` (N,)."""
    z = np.atleast_2d(z)
    means = z[np.arange(len(z)), 3 + (np.asarray(phase, dtype=np.int64) % z[:, 2].astype(np.int64))]
    family = z[:, 0].astype(np.int64)
    out = np.empty(len(z), dtype=np.int64)
    for code, rows in ((c, np.flatnonzero(family == c)) for c in range(len(FAMILIES))):
        if rows.size == 0:
            continue
        m = means[rows]
        if FAMILIES[code] == "poisson":
            out[rows] = rng.poisson(m)
        elif FAMILIES[code] == "geometric":
            out[rows] = rng.geometric(1.0 / (m + 1.0)) - 1
        else:
            k = z[rows, 1]
            out[rows] = rng.negative_binomial(k, k / (k + m))
    return out


Z_TEST = (z_of(DemandModel.stationary("poisson", 10.0)), z_of(DemandModel.stationary("geometric", 10.0)))
"""The demand of the 16 instances of Lyu, Zhang & Xin (2024); the training set is the learner's protocol's."""
TRAIN_Z_SAMPLE = 64
"""Demand processes in the "train" z set of an env with `problems` (drawn with seed 0)."""


def situation_names(observation: str) -> tuple[str, ...]:
    head = ("demand",) if observation == "demand" else ("sales", "stockout")
    return head + ("cycle_length", "cycle_position")


def state_names(max_lead_time: int = MAX_LEAD_TIME) -> tuple[str, ...]:
    return (("onhand",) + tuple(f"in_transit_{j}" for j in range(1, max_lead_time))
            + ("lead_time", "penalty", "holding"))


def make_spec(lead_time: int = 1, lost_sales_penalty: float = 5.0, holding_cost: float = 1.0,
              observation: str = "censored", max_order: int = MAX_ORDER, max_lead_time: int = MAX_LEAD_TIME,
              episode_length: int = EPISODE_LENGTH, problems: ProblemDistribution | dict | None = None,
              recorder: str | None = None) -> CSMDPSpec:
    """The spec of the lost-sales env (its names depend on the observation mode and the padding; with
    `problems`, a "train" z set samples the distribution)."""
    if observation not in OBSERVATIONS:
        raise ValueError(f"lost sales: observation must be one of {', '.join(OBSERVATIONS)}, got {observation!r}")
    if int(max_order) != max_order or max_order < 1:
        raise ValueError(f"lost sales: max_order must be an integer >= 1, got {max_order}")
    if recorder not in RECORDERS:
        raise ValueError(f"lost sales: recorder must be one of {RECORDERS}, got {recorder!r}")
    if int(lead_time) != lead_time or not 0 <= lead_time <= max_lead_time:
        raise ValueError(f"lost sales: lead_time must be an integer in 0..{max_lead_time}, got {lead_time}")
    z_sets = {"test": Z_TEST}
    if problems is not None:
        problems = ProblemDistribution.of(problems)
        if problems.max_lead_time > max_lead_time:
            raise ValueError(f"lost sales: the problems' lead times reach {problems.max_lead_time}, above "
                             f"max_lead_time {max_lead_time}")
        z_sets["train"] = tuple(map(tuple, problems.sample(TRAIN_Z_SAMPLE, np.random.default_rng(0))["z"]))
    return CSMDPSpec(name="lost_sales", state_names=state_names(max_lead_time),
                     situation_names=situation_names(observation), action_names=("order",), z_names=Z_NAMES,
                     action_low=(0.0,), action_high=(float(max_order),), episode_length=int(episode_length),
                     z_sets=z_sets, dt=1.0)


RECORDERS = (None, "base_stock")
"""How censored situation sequences are made without an agent (`CycleSituation.sample`): None refuses (they depend
on the orders placed), "base_stock" records the sales a warehouse ordering by a newsvendor base-stock rule would."""


def recording_levels(z: np.ndarray, lead_time: np.ndarray, penalty: np.ndarray, holding: np.ndarray) -> np.ndarray:
    """The "base_stock" recorder's order-up-to levels: the p / (p + h) quantile of a normal approximation of
    demand over L + 1 periods (mean and variance of the cycle's average period). A warehouse's ordinary rule,
    not a tuned one: the sales it records are what an offline history would hold."""
    from scipy.stats import norm

    z = np.atleast_2d(z)
    cycle = z[:, 2].astype(np.int64)
    valid = np.arange(z.shape[1] - 3)[None, :] < cycle[:, None]
    m = np.where(valid, z[:, 3:], 0.0).sum(-1) / cycle
    family = z[:, 0].astype(np.int64)
    var = np.select([family == 0, family == 1], [m, m * (m + 1.0)], m + m * m / np.maximum(z[:, 1], 1e-9))
    k = np.asarray(lead_time, dtype=np.float64) + 1.0
    q = np.asarray(penalty, dtype=np.float64) / (np.asarray(penalty, dtype=np.float64) + holding)
    return np.maximum(np.rint(k * m + norm.ppf(q) * np.sqrt(k * var)), 0.0).astype(np.int64)


class CycleSituation(SituationProcess):
    """The situation without an agent: in `observation="demand"` mode last period's demand and the known cycle
    position (a Markov process of z); in censored mode sales depend on the orders placed, so sequences come
    only from a recorder (`RECORDERS`) run over whole episodes (`sample`), never step by step."""

    z_names = Z_NAMES

    def __init__(self, observation: str, recorder: str | None = None, lead_time=1, penalty=5.0, holding=1.0,
                 problems: ProblemDistribution | None = None, max_lead_time: int = MAX_LEAD_TIME):
        if recorder not in RECORDERS:
            raise ValueError(f"lost sales: recorder must be one of {RECORDERS}, got {recorder!r}")
        self.observation, self.recorder = observation, recorder
        self.lead_time, self.penalty, self.holding = lead_time, penalty, holding
        self.problems, self.max_lead_time = problems, max_lead_time
        self.names = situation_names(observation)

    def _refuse(self):
        if self.observation != "demand":
            raise ValueError("lost sales: censored sales depend on the orders placed; record them with a policy "
                             "(or read a warehouse's history: cogol situations from-history, or the env kwarg "
                             "recorder=\"base_stock\") instead of generating them without one")

    def initial(self, z, rng):
        self._refuse()
        z = np.atleast_2d(z)
        return np.column_stack([np.zeros(len(z)), z[:, 2], np.zeros(len(z))])

    def step(self, c, z, rng):
        self._refuse()
        z = np.atleast_2d(z)
        pos = c[:, -1].astype(np.int64)
        return np.column_stack([draw(z, pos, rng), z[:, 2], (pos + 1) % z[:, 2].astype(np.int64)]).astype(float)

    def sample(self, z, length, rng):
        """Sequences c_1:T per z row; censored ones recorded by the recorder from a cold start (c_1: the empty
        shelf's), under the env's L, p, h or, with `problems`, under L, p, h drawn per sequence."""
        if self.observation == "demand" or self.recorder is None:
            return super().sample(z, length, rng)
        z = np.atleast_2d(np.asarray(z, dtype=np.float64))
        n = len(z)
        if self.problems is not None:
            drawn = self.problems.sample(n, rng)
            lead, pen, hold = drawn["lead_time"], drawn["penalty"], drawn["holding"]
        else:
            lead, pen, hold = (np.broadcast_to(np.asarray(v), (n,)).copy()
                               for v in (self.lead_time, self.penalty, self.holding))
        demand = np.column_stack([draw(z, np.full(n, t), rng) for t in range(length - 1)]) if length > 1 \
            else np.zeros((n, 0), dtype=np.int64)
        return recorded_situations(z, demand, lead, pen, hold, self.max_lead_time)


def recorded_situations(z, demand, lead_time, penalty, holding, max_lead_time: int = MAX_LEAD_TIME) -> np.ndarray:
    """The censored situations c_1 .. c_{T+1} (N, T + 1, 4) a warehouse records over the demand (N, T) of its z rows
    under the "base_stock" recorder from a cold start: c_1 the empty shelf's (no sales, a stock-out), then each
    period's sales, stock-out flag and the cycle."""
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    demand = np.asarray(demand)
    n, length = demand.shape
    plant = LostSalesBatch(n, lead_time, penalty, holding, max_lead_time)
    level = recording_levels(z, lead_time, penalty, holding)
    out = np.empty((n, length + 1, 4))
    cycle = z[:, 2]
    out[:, 0] = np.column_stack([np.zeros(n), np.ones(n), cycle, np.zeros(n)])
    for t in range(length):
        got = plant.step(capped_base_stock(level, plant.position), demand[:, t])
        out[:, t + 1] = np.column_stack([got.sales, got.stockout, cycle, (t + 1) % cycle])
    return out


def period_terms(out, arrived, penalty, holding) -> dict[str, np.ndarray]:
    """A period's `info` terms (units as floats, so that the sim's reward message carries them): the plant's
    outcome, the units that reached the shelf, and the money terms of the profit form that `InventoryKPI` sums:
    revenue = p x sales (the margin a unit sold earns), holding_cost = h x on hand, no ordering or goodwill cost
    (a lost unit costs the margin it did not earn: `lost_margin` = p x lost, the cost form's penalty), so its
    profit is the literature's p x sales - h x on hand and cost = holding_cost + lost_margin."""
    f = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731
    zero = np.zeros(len(out.demand))
    return {"demand": f(out.demand), "sales": f(out.sales), "lost_units": f(out.lost), "stockout": out.stockout,
            "arrived": f(arrived), "ordered": f(out.ordered), "on_hand": f(out.onhand), "cost": f(out.cost),
            "profit": f(out.profit), "revenue": penalty * f(out.sales), "ordering_cost": zero,
            "holding_cost": holding * f(out.onhand), "lost_sales_cost": zero, "lost_margin": penalty * f(out.lost)}


class LostSalesVec(BatchedCSMDP):
    """N lost-sales systems, each with its demand process z (autoreset, cold starts): with the same L, p, h, or
    with `problems` each its own problem drawn at every reset."""

    def __init__(self, num_envs: int = 1, z=None, z_set: str | None = None, autoreset: bool = True,
                 episode_length: int | None = None, lead_time: int = 1, lost_sales_penalty: float = 5.0,
                 holding_cost: float = 1.0, observation: str = "censored", max_order: int = MAX_ORDER,
                 max_lead_time: int = MAX_LEAD_TIME, problems: ProblemDistribution | dict | None = None,
                 recorder: str | None = None):
        """`z_set` None: "train" (the distribution's draws) with `problems`, else "test"."""
        z_set = z_set or ("train" if problems is not None else "test")
        self.spec_ = make_spec(lead_time, lost_sales_penalty, holding_cost, observation, max_order, max_lead_time,
                               episode_length or EPISODE_LENGTH, problems, recorder)
        self.problems = None if problems is None else ProblemDistribution.of(problems)
        self._z_from_problems = self.problems is not None and z_set == "train"
        """With problems: z drawn from them in the "train" z set; another set (the oracle's "test") gives z from
        its rows, while L, p, h are still drawn."""
        self.observation, self.max_order = observation, int(max_order)
        self.process = CycleSituation(observation, recorder, lead_time, lost_sales_penalty, holding_cost,
                                      self.problems, max_lead_time)
        self.plant = LostSalesBatch(num_envs, lead_time, lost_sales_penalty, holding_cost, max_lead_time)
        self._end_onhand = np.zeros(num_envs, dtype=np.int64)
        """On hand at the end of each env's last period (the arrivals since are the shelf's difference)."""
        super().__init__(num_envs, z, z_set, autoreset, episode_length)

    def _check_z(self, z):
        z = super()._check_z(z)
        for row in z:
            model_of(row)
        return z

    def _start(self, idx, situation=None):
        if self.problems is not None:
            drawn = self.problems.sample(len(idx), self._rng)
            self.plant.lead_time[idx] = drawn["lead_time"]
            self.plant.penalty[idx] = drawn["penalty"]
            self.plant.holding[idx] = drawn["holding"]
            self.z[idx] = drawn["z"] if self._fixed_z is None and self._z_from_problems else self._draw_z(idx)
        else:
            self.z[idx] = self._draw_z(idx)
        self.t[idx] = 0
        self.plant.reset(idx)
        self._end_onhand[idx] = 0
        self.c[idx] = 0.0
        if self.observation == "censored":
            self.c[idx, 1] = 1.0  # nothing on hand: a stock-out
        self.c[idx, -2] = self.z[idx, 2]
        self.c[idx, -1] = 0.0

    def _reset_plant(self, idx, rng):  # the plant's cold start is in _start
        self.plant.reset(idx)

    def _plant_state(self):
        p = self.plant
        return np.column_stack([p.onhand, p.in_transit(), p.lead_time, p.penalty, p.holding]).astype(np.float64)

    def _demand(self) -> np.ndarray:
        if self.situation_source is not None:
            d = np.asarray(self.situation_source.situations(np.arange(self.num_envs), self.t), dtype=np.float64)
            d = d.reshape(self.num_envs, -1)[:, 0]
            if not np.all(np.isfinite(d)) or np.any(d < 0):
                raise ValueError("lost sales: a situation source must give demand >= 0 in its first channel")
            return np.rint(d).astype(np.int64)
        return draw(self.z, self.t, self._rng)

    def _plant_step(self, action, situation):
        order = np.rint(np.clip(action[:, 0], 0, self.max_order)).astype(np.int64)
        shelf = self.plant.onhand.copy()  # on hand at the order: what arrived since the last period ended, and more
        out = self.plant.step(order, self._demand())
        arrived = shelf - self._end_onhand + np.where(self.plant.lead_time == 0, out.ordered, 0)
        self._end_onhand = out.onhand.copy()
        return -out.cost, np.zeros(self.num_envs, dtype=bool), period_terms(out, arrived, self.plant.penalty,
                                                                            self.plant.holding)

    def step(self, actions):
        """As `BatchedCSMDP.step`, but c_{t+1} is what the period just played shows (not a draw of p_z)."""
        if self._needs_reset:
            raise RuntimeError("lost sales: call reset() before step()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 1) if np.size(actions) == self.num_envs \
            else None
        if a is None or not np.all(np.isfinite(a)):
            raise ValueError(f"lost sales: action must be {self.num_envs} finite orders, "
                             f"got {np.shape(actions)}")
        reward, terminated, terms = self._plant_step(a, self.c)
        seen = terms["demand"] if self.observation == "demand" else terms["sales"]
        head = [seen[:, None]] if self.observation == "demand" else [seen[:, None], terms["stockout"][:, None]]
        cycle = self.z[:, 2]
        self.t += 1
        self.c = np.column_stack(head + [cycle, self.t % cycle]).astype(np.float64)
        return self._end_step(reward, terminated, terms)


class LostSalesEnv(SingleCSMDPEnv):
    batched_cls = LostSalesVec

    def __init__(self, z=None, z_set: str = "test", **kwargs):
        super().__init__(z=z, z_set=z_set, **kwargs)


def warehouse_values(info, state: np.ndarray) -> np.ndarray:
    """A period's `warehouse` values (`cogol_ros.envs.warehouse_message.WAREHOUSE_TERMS`, one SKU): sales, demand, lost
    units, arrived, ordered, and the on hand at the period's end (what its holding cost counts)."""
    return np.array([float(np.asarray(info[t]).ravel()[0]) for t in WAREHOUSE_TERMS], dtype=np.float64)


def kwargs_from_names(state, situation, action) -> dict | None:
    """The env_kwargs a recording's channel names imply (the observation mode, the pipeline's padding), or None when
    they are not the lost-sales env's."""
    state, situation = tuple(state or ()), tuple(situation or ())
    if not ({"lead_time", "penalty", "holding"} <= set(state) or "cycle_position" in situation):
        return None
    kw: dict = {}
    if situation:
        kw["observation"] = "censored" if "stockout" in situation else "demand"
    if state:
        kw["max_lead_time"] = 1 + sum(n.startswith("in_transit_") for n in state)
    return kw


ADAPTER = EnvAdapter(
    step_topics=(StepTopic("action_cmd", lambda info, state: np.atleast_1d(info["ordered"])),
                 StepTopic("warehouse", warehouse_values, lambda spec: tuple(warehouse_names(1)))),
    monitors=(Monitor("kpi_node", "sim_node", "kpi_node", listens=("warehouse", "reward"), publishes=("kpi",)),),
    kwargs_from_names=kwargs_from_names,
    kpis=(KPI("profit_per_period", "profit/period", ".2f"), KPI("cost_per_period", "cost/period", ".2f"),
          KPI("fill_rate", "fill rate"), KPI("cycle_service_level", "no stock-out"),
          KPI("mean_on_hand", "mean on hand", ".1f")),
    report_section="cogol_ros.deploy.report_sections:LostSalesSection",
    demo="cogol_bringup.demo:lost_sales_demo",
)
"""The lost-sales env's deployment: as the seasonal warehouse's, the sim publishes the order it placed
(`action_cmd`) and the period's terms (`warehouse`, one SKU), which `kpi_node` turns into live KPIs (profit in the
literature's form, fill rate, share of periods without a lost sale). Its reward message carries every period term
(`period_terms`), from which `cogol report` gives the literature's figures per period; `cogol demo` runs one of the
benchmark's instances through the stack."""
