"""Inventory: one warehouse orders k SKUs with lead time L against seasonal, autocorrelated demand.

Pure numpy plant (no MuJoCo), batched over N warehouses. Each day t the warehouse sees its stock,
the orders in transit and today's demand with the calendar, orders up to `max_order` units per SKU,
and sells what it can; unmet demand is lost (no backorders). The demand pattern z is shared by all
SKUs (one product category: "ice cream" is strongly seasonal and noisy, "daily necessities" flat and
steady); each SKU draws its own noise.

The action (constructor kwarg `action`) is by default an **order-up-to target** per SKU, in units of
inventory position (on hand plus in transit) after ordering: the order placed is
clip(target - position, 0, max_order), the quantity a warehouse system receives, in `info["ordered"]`.
Targets lie in [0, (L + 1) max_order], the largest position the order cap can refill over the L + 1
days an order covers. `action="order_quantity"` makes the action the order itself, in [0, max_order].
`action="days_of_cover"` makes it the target in **days of cover** of a demand forecast: target_i =
cover_i x f+_i with cover_i in [0, 3 (L + 1)] days, f+_i = alpha d_i,t + (1 - alpha) f_i,t the
exponentially weighted mean demand through today (alpha = `forecast_alpha`, 0.3). The forecast f_i,t
(through yesterday; f_1 = d_1) is then part of the state (`forecast_i`), so the env stays Markov in
(s, c): s' is a function of s, a and c. A cover is scale-free, as a practitioner states stock: the same
number of days is right for a slow SKU and a fast one. `action="cover_factor"` writes the cover as a
factor on a base cover: cover_i = base_cover x exp(a_i), a_i in [-ln 2, ln 2] (half to twice the base);
with base_cover = theta (L + 1) and forecast_alpha = alpha of an EWMA order-up-to rule, a = 0 *is* that
rule, and a policy learns where to deviate from it (a residual on the rule a practitioner deploys).

| space       | channels                                              | notes                                    |
|-------------|-------------------------------------------------------|------------------------------------------|
| state s     | onhand_i (i < k), pipeline_i_j (i < k, j < L)         | units; pipeline_i_j arrives in j days    |
| situation c | demand_i (i < k), calendar_cos, calendar_sin          | units/day; day of a 364-day year on S^1  |
| action a    | order_up_to_i in [0, (L + 1) max_order] (default)     | position after ordering, units           |
|             | or order_i in [0, max_order] (order_quantity)         | units ordered today, arrive in L days    |
|             | or cover_i in [0, 3 (L + 1)] (days_of_cover)          | position after ordering, days of f+_i    |
|             | or cover_factor_i in [-ln 2, ln 2] (cover_factor)     | cover = base_cover exp(a), days of f+_i  |
| (cover)     | state also has forecast_i (the two cover actions)     | EWMA of demand through yesterday         |
| z           | level, amplitude, period, autocorrelation, noise      | sets below (train has a gap)             |

Timing of day t: the shipment due today (pipeline_i_0) arrives, available = onhand + pipeline_i_0,
sales = min(available, demand), lost = demand - sales, onhand' = available - sales; the order a_t
enters the pipeline at j = L - 1 and is on the shelf for the sales of day t + L. So the inventory
position onhand + sum_j pipeline_i_j plus the order covers the demand of days t .. t + L (the
position after ordering is `info["position"]`).

Reward r(s, a, c) = sum over SKUs of price * sales - unit_cost * order - holding_cost * onhand'
- lost_sales_cost * lost (revenue, ordering, holding, goodwill); all terms are in `info`.

Demand process (Markov in c given z): the calendar day D_t in {0..363} is c's angle 2 pi D_t / 364
and advances by one each step, so any period dividing 364 (7, 28, 91, 364, ...) makes the seasonal mean
m_t = level * (1 + amplitude * sin(2 pi D_t / period)) a function of c. The log deviation is AR(1),
x_{t+1} = rho x_t + noise eps, started stationary (variance v = noise^2 / (1 - rho^2)), and
d_t = m_t exp(x_t - v / 2), so E[d_t] = m_t and x_t = log(d_t / m_t) + v / 2 is recovered from c and z.
Episodes are 100 days from a uniformly random calendar day; dt = 1 day.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cogol_ros.envs.adapters import KPI, EnvAdapter, Monitor, StepTopic
from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess
from cogol_ros.envs.lost_sales import capped_base_stock
from cogol_ros.envs.warehouse_message import WAREHOUSE_TERMS, warehouse_names  # noqa: F401  (the sim's message)

DAYS_PER_YEAR = 364
EPISODE_LENGTH = 100
MAX_ORDER = 100.0
ACTIONS = ("order_up_to", "order_quantity", "days_of_cover", "cover_factor")
"""What the action is: an order-up-to target (position after ordering, units), the order quantity, the
target in days of cover of the state's demand forecast, or that cover as a log-factor on a base cover."""
COVER_ACTIONS = ("days_of_cover", "cover_factor")
"""The actions counted in days of the forecast (the state then carries the forecast)."""
COVER_KWARGS = ("forecast_alpha", "base_cover")
"""The env_kwargs that only say what a cover action is counted in (nothing of the stock or the demand)."""
BASE_COVER = 3.0
"""Default base cover of `cover_factor`, days (the L + 1 = 3 days an order covers at the default lead time)."""
FACTOR_RANGE = float(np.log(2.0))
"""`cover_factor` actions lie in [-FACTOR_RANGE, FACTOR_RANGE]: half to twice the base cover."""
FORECAST_ALPHA = 0.3
"""Smoothing of the days-of-cover forecast: fixed a priori at the fast end of the usual 0.1-0.3, since
the agent has the calendar and its belief for the slower structure."""
COVER_PERIODS = 3
"""The days-of-cover range is [0, COVER_PERIODS (L + 1)] days: three protection periods."""
MIN_DEMAND_RATIO = 1e-6
"""Demand below this fraction of the seasonal mean (only from an external feed: the process itself
never makes it) is read as this fraction, so log(d / m) stays finite."""

Z_NAMES = ("level", "amplitude", "period", "autocorrelation", "noise")

# (level units/day, seasonal amplitude, period days, AR(1) rho, log-noise std)
Z_TRAIN = (
    (10.0, 0.0, 7.0, 0.2, 0.05),    # daily necessities: flat, steady
    (20.0, 0.1, 7.0, 0.3, 0.10),    # weekly staple
    (10.0, 0.4, 91.0, 0.6, 0.25),   # quarterly seasonal snack
    (20.0, 0.5, 364.0, 0.7, 0.30),  # ice cream, mild
)
Z_TEST_INTERP = (                   # in the gap: level, amplitude, rho and noise between the train ones
    (15.0, 0.25, 91.0, 0.5, 0.15),
    (15.0, 0.25, 7.0, 0.4, 0.20),
)
Z_TEST_EXTRAP = (                   # outside: stronger season and noise, a period not trained, lower level
    (30.0, 0.8, 364.0, 0.8, 0.40),  # ice cream, strong
    (10.0, 0.6, 28.0, 0.6, 0.30),   # monthly promotion cycle
    (5.0, 0.0, 7.0, 0.1, 0.05),     # slow, steady
)


@dataclass(frozen=True)
class InventoryConfig:
    """Economics and initial stock (per unit, per SKU); the spec-shaping sizes are constructor kwargs."""

    price: float = 1.0
    """Revenue per unit sold."""
    unit_cost: float = 0.6
    """Cost per unit ordered, paid when the order is placed."""
    holding_cost: float = 0.05
    """Cost per unit left on hand at the end of a day."""
    lost_sales_cost: float = 0.2
    """Goodwill penalty per unit of demand not met (on top of the margin lost)."""
    initial_onhand_max: float = 40.0
    """On-hand stock at reset is uniform in [0, this], independent of z (s_1 reveals nothing of z)."""
    initial_pipeline_max: float = 20.0
    """Each pipeline slot at reset is uniform in [0, this]."""

    def __post_init__(self):
        for name in ("price", "unit_cost", "holding_cost", "lost_sales_cost",
                     "initial_onhand_max", "initial_pipeline_max"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"InventoryConfig.{name} must be finite and >= 0, got {value}")


def _check_sizes(num_skus: int, lead_time: int, max_order: float, action: str = ACTIONS[0],
                 forecast_alpha: float = FORECAST_ALPHA, base_cover: float = BASE_COVER) -> None:
    if not (np.isfinite(forecast_alpha) and 0.0 < forecast_alpha <= 1.0):
        raise ValueError(f"inventory: forecast_alpha must be in (0, 1], got {forecast_alpha}")
    if not (np.isfinite(base_cover) and base_cover > 0.0):
        raise ValueError(f"inventory: base_cover must be finite and > 0 (days), got {base_cover}")
    if action not in ACTIONS:
        raise ValueError(f"inventory: action must be one of {', '.join(ACTIONS)}, got {action!r}")
    if int(num_skus) != num_skus or num_skus < 1:
        raise ValueError(f"inventory: num_skus must be an integer >= 1, got {num_skus}")
    if int(lead_time) != lead_time or lead_time < 1:
        raise ValueError(f"inventory: lead_time must be an integer >= 1 (days), got {lead_time}")
    if not (np.isfinite(max_order) and max_order > 0):
        raise ValueError(f"inventory: max_order must be finite and > 0, got {max_order}")


def state_names(num_skus: int, lead_time: int, action: str = ACTIONS[0]) -> tuple[str, ...]:
    """onhand_i, then pipeline_i_j SKU-major (the layout of `split_state`), then forecast_i for the
    days-of-cover action."""
    return (tuple(f"onhand_{i}" for i in range(num_skus))
            + tuple(f"pipeline_{i}_{j}" for i in range(num_skus) for j in range(lead_time))
            + (tuple(f"forecast_{i}" for i in range(num_skus)) if action in COVER_ACTIONS else ()))


def order_names(num_skus: int) -> tuple[str, ...]:
    """The orders placed, order_i: the action of `action="order_quantity"` and `info["ordered"]` always."""
    return tuple(f"order_{i}" for i in range(num_skus))


def action_names(num_skus: int, action: str = ACTIONS[0]) -> tuple[str, ...]:
    """order_up_to_i (targets), order_i (quantities), cover_i (days of cover) or cover_factor_i."""
    if action in COVER_ACTIONS:
        return tuple(f"{'cover' if action == 'days_of_cover' else 'cover_factor'}_{i}" for i in range(num_skus))
    return tuple(f"order_up_to_{i}" for i in range(num_skus)) if action == "order_up_to" else order_names(num_skus)


def action_high(lead_time: int, max_order: float, action: str = ACTIONS[0]) -> float:
    """The top of the action range: (L + 1) max_order units, max_order, COVER_PERIODS (L + 1) days, or
    FACTOR_RANGE (the bottom is 0, or -FACTOR_RANGE for the factor)."""
    return {"order_up_to": max_target(lead_time, max_order), "order_quantity": float(max_order),
            "days_of_cover": float(COVER_PERIODS * (lead_time + 1)), "cover_factor": FACTOR_RANGE}[action]


def max_target(lead_time: int, max_order: float) -> float:
    """The top of the order-up-to range: (L + 1) max_order, what the order cap refills in L + 1 days."""
    return (lead_time + 1) * float(max_order)


def situation_names(num_skus: int) -> tuple[str, ...]:
    return tuple(f"demand_{i}" for i in range(num_skus)) + ("calendar_cos", "calendar_sin")


# Valid situation values, checked on every loaded situation file (cogol_ros.data.checks).
SITUATION_RANGES = {"demand_*": (0.0, np.inf)}
"""Demand is never negative."""
UNIT_CIRCLES = (("calendar_cos", "calendar_sin"),)
"""The calendar is an angle on the unit circle."""
ADVANCING_CIRCLES = UNIT_CIRCLES
"""The calendar moves forward within every sequence (a day per step)."""


def make_spec(num_skus: int = 1, lead_time: int = 2, max_order: float = MAX_ORDER,
              action: str = ACTIONS[0], forecast_alpha: float = FORECAST_ALPHA,
              base_cover: float = BASE_COVER) -> CSMDPSpec:
    """The spec of an inventory with `num_skus` SKUs, `lead_time` days and an `action` of ACTIONS (its
    names and action bounds depend on them)."""
    _check_sizes(num_skus, lead_time, max_order, action, forecast_alpha, base_cover)
    high = action_high(lead_time, max_order, action)
    low = -high if action == "cover_factor" else 0.0
    return CSMDPSpec(
        name="inventory",
        state_names=state_names(num_skus, lead_time, action),
        situation_names=situation_names(num_skus),
        action_names=action_names(num_skus, action),
        z_names=Z_NAMES,
        action_low=(low,) * num_skus,
        action_high=(high,) * num_skus,
        episode_length=EPISODE_LENGTH,
        z_sets={
            "train": Z_TRAIN,
            "test": Z_TEST_INTERP + Z_TEST_EXTRAP,
            "test_interp": Z_TEST_INTERP,
            "test_extrap": Z_TEST_EXTRAP,
            # a validation split of the training patterns (lab.reproduce.tuning): fit the three milder
            # ones, hold out the most seasonal and noisy, as the test patterns extrapolate in season and noise
            "train_inner": Z_TRAIN[:3],
            "val_extrap": Z_TRAIN[3:],
        },
        dt=1.0,
    )


SPEC = make_spec()


def warehouse_values(info, state: np.ndarray) -> np.ndarray:
    """A day's `warehouse` values from one env's step info (each term (k,)) and the state after it (onhand_i
    lead it): every SKU's sales, then demand, ..., then on hand."""
    k = len(info["sales"])
    return np.concatenate([np.asarray(info[t], dtype=np.float64) for t in WAREHOUSE_TERMS[:-1]]
                          + [np.asarray(state[:k], dtype=np.float64)])


def kwargs_from_names(state, situation, action) -> dict | None:
    """The sizes a recording's channel names imply (num_skus, lead_time, action), or None when they are not an
    inventory's (no demand_ or onhand_ channel)."""
    names = set(situation or ()) | set(state or ())
    if not any(n.startswith(("demand_", "onhand_")) for n in names):
        return None
    sizes: dict = {}
    if situation is not None:
        sizes["num_skus"] = sum(n.startswith("demand_") for n in situation)
    elif state is not None:
        sizes["num_skus"] = sum(n.startswith("onhand_") for n in state)
    if state is not None:
        sizes["lead_time"] = sum(n.startswith("pipeline_0_") for n in state)
    if action is not None:
        sizes["action"] = ("order_up_to" if all(n.startswith("order_up_to_") for n in action) else
                           "cover_factor" if all(n.startswith("cover_factor_") for n in action) else
                           "days_of_cover" if all(n.startswith("cover_") for n in action) else "order_quantity")
    return sizes


def demand_step(c: np.ndarray, nxt: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The next day's per-SKU demand (pooled) and the calendar's step in days over a transition."""
    k = c.shape[1] - 2
    day = np.arctan2(nxt[:, -1], nxt[:, -2]) - np.arctan2(c[:, -1], c[:, -2])
    return {"demand": nxt[:, :k].ravel(), "calendar_step_days": ((day + np.pi) % (2 * np.pi) - np.pi) * 364 / (2 * np.pi)}


ADAPTER = EnvAdapter(
    step_topics=(StepTopic("action_cmd", lambda info, state: info["ordered"]),
                 StepTopic("warehouse", warehouse_values, lambda spec: tuple(warehouse_names(spec.action_dim)))),
    monitors=(Monitor("kpi_node", "sim_node", "kpi_node", listens=("warehouse", "reward"), publishes=("kpi",)),),
    kwargs_from_names=kwargs_from_names,
    kpis=(KPI("fill_rate", "fill rate"), KPI("cycle_service_level", "cycle service"), KPI("profit", "profit", ".2f"),
          KPI("mean_on_hand", "mean on hand", ".1f"), KPI("days_of_cover", "days of cover", ".2f")),
    report_section="cogol_ros.deploy.report_sections:InventorySection",
    evaluation="cogol_ros.inventory.base_stock:kpi_evaluation",
    demo="cogol_bringup.demo:warehouse_demo",
    transition_quantities=demand_step,
    level_channels=lambda spec: spec.situation_dim - 2,
)
"""State, situation and action travel as named vectors. The sim publishes the order it placed (`action_cmd`: what a
warehouse system receives, so the policy node does not mirror its targets there) and the day's per-SKU terms
(`warehouse`); `kpi_node` turns them into live KPIs (`kpi`). The report rebuilds the days and their KPIs,
`cogol eval` prints the KPIs per pattern, `cogol demo` replays a warehouse's demand history; the relabel check
compares the demand (also its conditional mean) and the calendar's step."""


def split_state(state: np.ndarray, num_skus: int, lead_time: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, k (1 + L)) state -> on-hand (N, k) and pipeline (N, k, L), pipeline[..., j] due in j days.
    A days-of-cover state (k (2 + L) channels) has its forecast last; it is left out here (`forecast`)."""
    state = np.atleast_2d(np.asarray(state, dtype=np.float64))
    if state.shape[1] not in (num_skus * (1 + lead_time), num_skus * (2 + lead_time)):
        raise ValueError(f"inventory: state must have {num_skus * (1 + lead_time)} channels (or "
                         f"{num_skus * (2 + lead_time)} with the days-of-cover forecast) for "
                         f"{num_skus} SKUs and lead time {lead_time}, got shape {state.shape}")
    end = num_skus * (1 + lead_time)
    return state[:, :num_skus], state[:, num_skus:end].reshape(-1, num_skus, lead_time)


def forecast(state: np.ndarray, num_skus: int, lead_time: int) -> np.ndarray:
    """The forecast channels (N, k) of a days-of-cover state: the EWMA demand through yesterday."""
    state = np.atleast_2d(np.asarray(state, dtype=np.float64))
    if state.shape[1] != num_skus * (2 + lead_time):
        raise ValueError(f"inventory: a days-of-cover state has {num_skus * (2 + lead_time)} channels for "
                         f"{num_skus} SKUs and lead time {lead_time}, got shape {state.shape}")
    return state[:, -num_skus:]


def cover_base(state: np.ndarray, demand: np.ndarray, num_skus: int, lead_time: int,
               alpha: float = FORECAST_ALPHA) -> np.ndarray:
    """f+ = alpha d_t + (1 - alpha) f_t, the forecast through today that a cover is counted in (N, k)."""
    d = np.maximum(np.atleast_2d(np.asarray(demand, dtype=np.float64))[:, :num_skus], 0.0)
    return alpha * d + (1.0 - alpha) * forecast(state, num_skus, lead_time)


def cover_days(action: np.ndarray, mode: str, base_cover: float = BASE_COVER) -> np.ndarray:
    """The cover in days that a cover action means: itself, or base_cover exp(a)."""
    a = np.asarray(action, dtype=np.float64)
    return base_cover * np.exp(a) if mode == "cover_factor" else a


def order_for_action(action: np.ndarray, state: np.ndarray, situation: np.ndarray, num_skus: int, lead_time: int,
                     max_order: float, mode: str = ACTIONS[0], alpha: float = FORECAST_ALPHA,
                     base_cover: float = BASE_COVER) -> np.ndarray:
    """The order placed (N, k) for an action of `mode` in (s_t, c_t): the one place the actions become
    orders (the env, the bag report)."""
    a = np.atleast_2d(np.asarray(action, dtype=np.float64))
    if mode == "order_quantity":
        return np.clip(a, 0.0, max_order)
    target = a
    if mode in COVER_ACTIONS:
        target = cover_days(a, mode, base_cover) * cover_base(state, situation, num_skus, lead_time, alpha)
    return order_for_target(target, inventory_position(state, num_skus, lead_time), max_order)


def action_for_target(target: np.ndarray, state: np.ndarray, situation: np.ndarray, num_skus: int, lead_time: int,
                      max_order: float, mode: str = ACTIONS[0], alpha: float = FORECAST_ALPHA,
                      base_cover: float = BASE_COVER) -> np.ndarray:
    """The action of `mode` that orders up to `target` (units) in (s_t, c_t), within the action's bounds (a
    cover's cap may bind; a zero forecast can only mean no stock): how a rule acts in any action."""
    target = np.maximum(np.asarray(target, dtype=np.float64), 0.0)
    if mode == "order_up_to":
        return np.minimum(target, max_target(lead_time, max_order))
    if mode == "order_quantity":
        return order_for_target(target, inventory_position(state, num_skus, lead_time), max_order)
    base = cover_base(state, situation, num_skus, lead_time, alpha)
    days = np.divide(target, base, out=np.zeros_like(target), where=base > 0)
    top = action_high(lead_time, max_order, mode)
    if mode == "days_of_cover":
        return np.minimum(days, top)
    factor = np.log(np.maximum(days, 1e-300) / base_cover)
    return np.clip(factor, -top, top)


def inventory_position(state: np.ndarray, num_skus: int, lead_time: int) -> np.ndarray:
    """On hand plus everything in transit, per SKU: (N, k (1 + L)) -> (N, k)."""
    onhand, pipeline = split_state(state, num_skus, lead_time)
    return onhand + pipeline.sum(-1)


def order_for_target(target: np.ndarray, position: np.ndarray, max_order: float) -> np.ndarray:
    """The order placed for an order-up-to target: clip(target - position, 0, max_order), per SKU (capped
    base-stock with the cap max_order)."""
    return capped_base_stock(np.asarray(target, dtype=np.float64), position, max_order)


def check_z(z: np.ndarray) -> np.ndarray:
    """Validate demand patterns (N, 5): the process is only Markov in c for periods dividing 364."""
    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    if z.ndim != 2 or z.shape[1] != len(Z_NAMES) or not np.all(np.isfinite(z)):
        raise ValueError(f"inventory: z must be finite (N, {len(Z_NAMES)}) ({', '.join(Z_NAMES)}), "
                         f"got shape {z.shape}")
    level, amplitude, period, rho, noise = z.T
    cycles = DAYS_PER_YEAR / np.where(period > 0, period, np.nan)
    problems = [
        (level <= 0, "level must be > 0"),
        ((amplitude < 0) | (amplitude >= 1), "amplitude must be in [0, 1) so the seasonal mean stays > 0"),
        (~(np.abs(cycles - np.rint(cycles)) < 1e-9), f"period must divide {DAYS_PER_YEAR} days "
                                                      "(1, 2, 4, 7, 13, 14, 26, 28, 52, 91, 182, 364)"),
        ((rho <= -1) | (rho >= 1), "autocorrelation must be in (-1, 1)"),
        (noise < 0, "noise must be >= 0"),
    ]
    for bad, message in problems:
        if np.any(bad):
            raise ValueError(f"inventory: {message}; bad z: {z[bad].tolist()}")
    return z


def seasonal_mean(z: np.ndarray, day: np.ndarray) -> np.ndarray:
    """m = level (1 + amplitude sin(2 pi day / period)): (N, 5), (N,) -> (N,)."""
    return z[:, 0] * (1.0 + z[:, 1] * np.sin(2 * np.pi * day / z[:, 2]))


def stationary_variance(z: np.ndarray) -> np.ndarray:
    """Variance of the stationary log-AR(1) deviation, noise^2 / (1 - rho^2): (N, 5) -> (N,)."""
    return z[:, 4] ** 2 / (1.0 - z[:, 3] ** 2)


def calendar_day(c: np.ndarray) -> np.ndarray:
    """The integer day {0..363} encoded by the calendar channels (the last two) of c: (N, dc) -> (N,)."""
    angle = np.arctan2(c[:, -1], c[:, -2])
    return np.rint(angle * DAYS_PER_YEAR / (2 * np.pi)).astype(np.int64) % DAYS_PER_YEAR


def calendar_channels(day: np.ndarray) -> np.ndarray:
    """(N,) day -> (N, 2) (cos, sin) of 2 pi day / 364."""
    angle = 2 * np.pi * np.asarray(day) / DAYS_PER_YEAR
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


class DemandProcess(SituationProcess):
    """Seasonal log-AR(1) demand per SKU plus the calendar; see the module docstring for p_z(c'|c)."""

    z_names = Z_NAMES

    def __init__(self, num_skus: int = 1):
        if int(num_skus) != num_skus or num_skus < 1:
            raise ValueError(f"inventory: num_skus must be an integer >= 1, got {num_skus}")
        self.num_skus = int(num_skus)
        self.names = situation_names(self.num_skus)

    def deviation(self, c: np.ndarray, z: np.ndarray) -> np.ndarray:
        """x_t = log(d_t / m_t) + v / 2 recovered from c and z: (N, dc), (N, 5) -> (N, k)."""
        m = seasonal_mean(z, calendar_day(c))[:, None]
        ratio = np.maximum(c[:, :self.num_skus] / m, MIN_DEMAND_RATIO)
        return np.log(ratio) + 0.5 * stationary_variance(z)[:, None]

    def _situation(self, x: np.ndarray, day: np.ndarray, z: np.ndarray) -> np.ndarray:
        demand = seasonal_mean(z, day)[:, None] * np.exp(x - 0.5 * stationary_variance(z)[:, None])
        return np.concatenate([demand, calendar_channels(day)], axis=-1)

    def _check_c(self, c: np.ndarray, z: np.ndarray) -> np.ndarray:
        c = np.asarray(c, dtype=np.float64)
        if c.shape != (len(z), self.dim) or not np.all(np.isfinite(c)):
            raise ValueError(f"inventory: situation must be finite ({len(z)}, {self.dim}) "
                             f"({', '.join(self.names)}), got shape {c.shape}")
        return c

    def initial(self, z, rng):
        z = check_z(z)
        day = rng.integers(DAYS_PER_YEAR, size=len(z))
        x = np.sqrt(stationary_variance(z))[:, None] * rng.standard_normal((len(z), self.num_skus))
        return self._situation(x, day, z)

    def step(self, c, z, rng):
        z = check_z(z)
        c = self._check_c(c, z)
        x = z[:, 3:4] * self.deviation(c, z) + z[:, 4:5] * rng.standard_normal((len(z), self.num_skus))
        return self._situation(x, (calendar_day(c) + 1) % DAYS_PER_YEAR, z)


class InventoryVec(BatchedCSMDP):
    """N warehouses with `num_skus` SKUs and `lead_time` days, stepped together (lost sales)."""

    spec_ = SPEC

    def __init__(self, num_envs: int = 1, z=None, z_set: str = "train", autoreset: bool = True,
                 episode_length: int | None = None, num_skus: int = 1, lead_time: int = 2,
                 max_order: float = MAX_ORDER, config: InventoryConfig | None = None, action: str = ACTIONS[0],
                 forecast_alpha: float = FORECAST_ALPHA, base_cover: float = BASE_COVER):
        self.spec_ = make_spec(num_skus, lead_time, max_order, action, forecast_alpha, base_cover)
        self.num_skus, self.lead_time, self.max_order = int(num_skus), int(lead_time), float(max_order)
        self.action = action
        """One of ACTIONS: the position after ordering (units or days of cover), or the order itself."""
        self.forecast_alpha = float(forecast_alpha)
        self.base_cover = float(base_cover)
        self.config = config or InventoryConfig()
        if not isinstance(self.config, InventoryConfig):
            raise ValueError(f"inventory: config must be an InventoryConfig, got {type(self.config).__name__}")
        self.process = DemandProcess(self.num_skus)
        super().__init__(num_envs, z, z_set, autoreset, episode_length)
        self._onhand = np.zeros((num_envs, self.num_skus))
        self._pipeline = np.zeros((num_envs, self.num_skus, self.lead_time))
        self._forecast = np.zeros((num_envs, self.num_skus if action in COVER_ACTIONS else 0))

    def _check_z(self, z):
        return check_z(super()._check_z(z))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """As `BatchedCSMDP.reset`; the option "initial_state" (N, ds) sets s_1 in place of the random
        draw (which is still made, so the env's later randomness is the same): episodes of several
        policies that start alike (common random numbers, e.g. when tuning a rule)."""
        obs, info = super().reset(seed=seed, options=options)
        if options and options.get("initial_state") is not None:
            s = np.array(options["initial_state"], dtype=np.float64)
            if s.shape != (self.num_envs, self.spec_.state_dim) or not np.all(np.isfinite(s)) or np.any(s < 0):
                raise ValueError(f"inventory: initial_state must be ({self.num_envs}, {self.spec_.state_dim}) "
                                 f"finite values >= 0 ({', '.join(self.spec_.state_names)}), got shape {s.shape}")
            self._onhand, self._pipeline = (a.copy() for a in split_state(s, self.num_skus, self.lead_time))
            if self.action in COVER_ACTIONS:
                self._forecast = forecast(s, self.num_skus, self.lead_time).copy()
            obs = self._obs()
        return obs, info

    def _reset_plant(self, idx, rng):
        cfg = self.config
        self._onhand[idx] = rng.uniform(0.0, cfg.initial_onhand_max, size=(len(idx), self.num_skus))
        self._pipeline[idx] = rng.uniform(0.0, cfg.initial_pipeline_max,
                                          size=(len(idx), self.num_skus, self.lead_time))
        if self.action in COVER_ACTIONS:  # f_1 = d_1: no demand seen before the first day (c is set first)
            self._forecast[idx] = np.maximum(self.c[idx, :self.num_skus], 0.0)

    def _plant_state(self):
        return np.concatenate([self._onhand, self._pipeline.reshape(self.num_envs, -1), self._forecast], axis=-1)

    def _plant_step(self, action, situation):
        cfg = self.config
        demand = np.maximum(situation[:, :self.num_skus], 0.0)  # an external feed may send negatives
        state = self._plant_state()
        position = self._onhand + self._pipeline.sum(-1)
        order = order_for_action(action, state, situation, self.num_skus, self.lead_time, self.max_order,
                                 self.action, self.forecast_alpha, self.base_cover)
        if self.action in COVER_ACTIONS:
            self._forecast = cover_base(state, situation, self.num_skus, self.lead_time, self.forecast_alpha)
        arrived = self._pipeline[:, :, 0].copy()
        available = self._onhand + arrived
        sales = np.minimum(available, demand)
        lost = demand - sales
        self._onhand = available - sales
        self._pipeline = np.concatenate([self._pipeline[:, :, 1:], order[:, :, None]], axis=-1)
        terms = {
            "revenue": cfg.price * sales.sum(-1),
            "ordering_cost": cfg.unit_cost * order.sum(-1),
            "holding_cost": cfg.holding_cost * self._onhand.sum(-1),
            "lost_sales_cost": cfg.lost_sales_cost * lost.sum(-1),
            "sales": sales,
            "demand": demand,
            "lost_units": lost,
            "arrived": arrived,
            "ordered": order.copy(),
            "position": position + order,
        }
        reward = terms["revenue"] - terms["ordering_cost"] - terms["holding_cost"] - terms["lost_sales_cost"]
        return reward, np.zeros(self.num_envs, dtype=bool), terms


class InventoryEnv(SingleCSMDPEnv):
    batched_cls = InventoryVec
