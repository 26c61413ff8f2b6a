"""The env sections of `cogol report` (`cogol_ros.deploy.report.ReportSection`), named by the envs' adapters.

* `TrackingSection`: the target angle (from the situation's cos/sin) and the robot angle (the state's joint
  position) against time, and the belief's mean/variance channels.
* `InventorySection`: the days rebuilt by the env itself (`InventoryVec`, one environment per day, started from
  the recorded state s_t with the recorded demand c_t and stepped with the order placed): on-hand, orders and
  demand per SKU, and the warehouse KPIs of `cogol_ros.inventory.kpi.InventoryKPI`. The order placed is
  `action_cmd` when the bag holds one per step (and it is not the policy node's mirror of its targets, which
  equals the action's effort), else the order the sim's rule gives for the recorded action paired by stamp with
  its state (`order_for_action` of the action clipped into its bounds and the state; the safe action, order
  nothing, where no action answers a state). Prices: the begin event's `config` (InventoryConfig fields) when it
  carries one, else `InventoryConfig` defaults; sizes from the topic names (and the event's `env_kwargs`). The
  rebuilt days' rewards are compared with the recorded ones (`reward_check`): a mismatch says the prices or the
  orders are not the sim's (in realtime mode the sim may apply an older step's action, which only the sim's own
  `action_cmd` records), and is written into the report's notes.
* `LostSalesSection`: the lost-sales model's periods as its sim recorded them (every period term travels in its
  reward message): the literature's profit and cost per period, fill rate and the share of periods without a lost
  sale (`InventoryKPI` over those terms), and on hand, orders, demand against sales.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from cogol_ros.deploy.report import Episode, Recording, ReportError, ReportSection, omitted, vectors
from cogol_ros.envs import get_spec

REWARD_TOLERANCE = 1e-9
"""Largest |rebuilt - recorded| step reward (relative to 1 + |reward|) that counts as the same day."""


class TrackingSection(ReportSection):
    """Target and robot angles, the belief's mean and variance."""

    needs = {"belief": "the belief panel"}

    def __init__(self, rec: Recording, notes: list[str]):
        super().__init__(rec, notes)
        self.belief_names = rec.first_names("belief")

    def episode(self, i: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        return {}, _tracking_series(self.rec.episodes[i], self.rec.steps[i], self.belief_names)

    def fields(self) -> dict[str, Any]:
        return {"belief_names": list(self.belief_names)} if self.belief_names else {}

    def plot(self, axes, s: dict[str, np.ndarray], row: dict[str, Any], tag: str, dt: float) -> None:
        a0, a1, a2 = axes
        for key, name in (("target_angle", "target"), ("robot_angle", "robot")):
            if key in s:
                a0.plot(np.arange(len(s[key])) * dt, s[key], label=name)
        if s.get("target_angle") is None and s.get("robot_angle") is None:
            omitted(a0, "angles: the bag has no state or situation topic")
        else:
            a0.set(title=f"{tag}: target and robot angle (unwrapped)", xlabel="t (s, sim)", ylabel="rad")
            a0.legend(fontsize=7)
        if "belief" in s:
            names, b = self.belief_names, s["belief"]
            t = np.arange(len(b)) * dt
            for j, n in enumerate(names):
                (a1 if n.startswith("b.mean") else a2).plot(t, b[:, j], label=n)
            a1.set(title=f"{tag}: belief mean", xlabel="t (s, sim)")
            a2.set(title=f"{tag}: belief variance", xlabel="t (s, sim)", yscale="log")
            a1.legend(fontsize=6)
            a2.legend(fontsize=6)
        else:
            omitted(a1, "belief: the bag has no belief topic")
            omitted(a2, "belief: the bag has no belief topic")


class InventorySection(ReportSection):
    """The recorded days rebuilt by the env: KPIs and their checks; on hand, orders and demand per SKU."""

    def __init__(self, rec: Recording, notes: list[str]):
        super().__init__(rec, notes)
        self.config, self.config_source = _inventory_config(rec.episodes)
        total = sum(len(s) for s in rec.steps)
        k = int(rec.env_kwargs["num_skus"])
        self.cmds: list[np.ndarray | None] = [None] * len(rec.episodes)
        if rec.cmds:
            if len(rec.cmds) == total and all(c.size == k for c in rec.cmds):  # one per step, in step order
                i = 0
                for e, steps in enumerate(rec.steps):
                    self.cmds[e] = np.asarray(rec.cmds[i:i + len(steps)]).reshape(len(steps), k)
                    i += len(steps)
            else:
                notes.append(f"action_cmd has {len(rec.cmds)} messages for {total} steps (or not {k} values each): "
                             "not one per step, so the orders are computed from the action and state instead")

    def episode(self, i: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        inv, series = _inventory_episode(self.rec.episodes[i], self.rec.steps[i], self.rec.env_kwargs, self.config,
                                         self.config_source, self.cmds[i], self.notes)
        return inv or {}, series

    def fields(self) -> dict[str, Any]:
        return {"config": {k: getattr(self.config, k) for k in self.config.__dataclass_fields__},
                "config_source": self.config_source}

    def plot(self, axes, s: dict[str, np.ndarray], row: dict[str, Any], tag: str, dt: float) -> None:
        a0, a1, a2 = axes
        for ax, key, title, empty in ((a0, "on_hand", "on hand", "on hand: no state topic"),
                                      (a1, "orders", "orders placed", "orders: no action or action_cmd topic"),
                                      (a2, "demand", "demand", "demand: no situation topic")):
            if key not in s:
                omitted(ax, empty)
                continue
            v = s[key]
            for j in range(v.shape[1]):
                ax.plot(np.arange(len(v)), v[:, j], label=f"SKU {j}", drawstyle="steps-post")
            ax.set(title=f"{tag}: {title} per SKU", xlabel="day", ylabel="units")
            ax.legend(fontsize=6)
        kp = row.get("kpis")
        if kp:
            kpi_caption(a0, f"fill {kp['fill_rate']:.3f}  CSL {kp['cycle_service_level']:.3f}  profit {kp['profit']:.1f}")


LOST_SALES_TERMS = ("sales", "demand", "lost_units", "arrived", "ordered", "on_hand", "cost", "profit", "revenue",
                    "ordering_cost", "holding_cost", "lost_sales_cost")
"""The period terms the lost-sales sim's reward message carries (`lost_sales_env.period_terms`) that the section
reads."""


class LostSalesSection(ReportSection):
    """The lost-sales periods as the sim recorded them (its reward message carries every period term): the
    literature's profit and cost per period, fill rate, share of periods without a lost sale, mean on hand; on
    hand, orders, and demand against sales over the periods."""

    needs = {"reward": "the lost-sales KPIs and panels"}

    def episode(self, i: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        from cogol_ros.inventory.kpi import InventoryKPI

        ep, steps = self.rec.episodes[i], self.rec.steps[i]
        rewards = ep.topics["reward"]
        have = [s for s in steps if s in rewards]
        if not have:
            return {}, {}
        names = rewards[have[0]].names
        missing = [t for t in LOST_SALES_TERMS if t not in names]
        if missing:
            self.notes.append(f"episode {ep.tag!r}: no lost-sales KPIs: its reward messages have no "
                              f"{', '.join(missing)} (not the lost-sales sim's)")
            return {}, {}
        terms = np.asarray([by_name_values(rewards[s], LOST_SALES_TERMS) for s in have])
        col = {t: terms[:, j] for j, t in enumerate(LOST_SALES_TERMS)}
        kpi = InventoryKPI(1, 1)
        for t in range(len(have)):
            kpi.add({k: v[t:t + 1] for k, v in col.items()}, col["on_hand"][t:t + 1])
        kpis = {n: float(v[0]) for n, v in kpi.per_stream().items()}
        days = len(have)
        kpis.update(profit_per_period=float(col["profit"].sum() / days), cost_per_period=float(col["cost"].sum() / days),
                    lost_units=float(col["lost_units"].sum()), periods=days)
        if days < len(steps):
            self.notes.append(f"episode {ep.tag!r}: {len(steps) - days} of its {len(steps)} periods have no reward "
                              "message: the KPIs count the others")
        if not np.isclose(kpis["profit"], col["profit"].sum(), rtol=1e-9, atol=1e-6):
            self.notes.append(f"episode {ep.tag!r}: the money terms' profit {kpis['profit']:.6g} is not the periods' "
                              f"{col['profit'].sum():.6g}")
        series = {"on_hand": col["on_hand"][:, None], "orders": col["ordered"][:, None],
                  "demand": np.column_stack([col["demand"], col["sales"]])}
        return {"kpis": kpis}, series

    def plot(self, axes, s: dict[str, np.ndarray], row: dict[str, Any], tag: str, dt: float) -> None:
        a0, a1, a2 = axes
        if not s:
            for ax in axes:
                omitted(ax, "lost sales: the bag has no lost-sales reward terms")
            return
        t = np.arange(len(s["on_hand"]))
        a0.plot(t, s["on_hand"][:, 0], drawstyle="steps-post")
        a0.set(title=f"{tag}: on hand at the period's end", xlabel="period", ylabel="units")
        a1.plot(t, s["orders"][:, 0], drawstyle="steps-post")
        a1.set(title=f"{tag}: orders placed", xlabel="period", ylabel="units")
        a2.plot(t, s["demand"][:, 0], label="demand", drawstyle="steps-post")
        a2.plot(t, s["demand"][:, 1], label="sales (what is recorded)", drawstyle="steps-post")
        a2.set(title=f"{tag}: demand and sales", xlabel="period", ylabel="units")
        a2.legend(fontsize=6)
        kp = row.get("kpis")
        if kp:
            kpi_caption(a0, f"profit/period {kp['profit_per_period']:.2f}  cost/period {kp['cost_per_period']:.2f}  "
                            f"fill {kp['fill_rate']:.3f}")


def kpi_caption(ax, text: str) -> None:
    """An episode's KPIs written in the top left corner of its first panel."""
    ax.text(0.01, 0.98, text, transform=ax.transAxes, va="top", fontsize=7)


def by_name_values(msg, names: tuple[str, ...]) -> list[float]:
    """A recorded message's position values of `names`, in that order."""
    index = {n: j for j, n in enumerate(msg.names)}
    return [float(msg.position[index[n]]) for n in names]


def _inventory_config(episodes: list[Episode]):
    from cogol_ros.envs.inventory import InventoryConfig

    for ep in episodes:
        cfg = (ep.begin or {}).get("config")
        if isinstance(cfg, dict):
            try:
                return InventoryConfig(**cfg), "episode event"
            except (TypeError, ValueError) as e:
                raise ReportError(f"episode {ep.tag!r}: its config {cfg} is not an InventoryConfig: {e}") from None
    return InventoryConfig(), "InventoryConfig defaults"


def inventory_days(state: np.ndarray, situation: np.ndarray, orders: np.ndarray, env_kwargs: dict,
                   config) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Each recorded day (T of them) stepped by the env itself: an `InventoryVec` of T environments, env t
    started from s_t with c_t and given the order placed on day t. Returns (info, reward (T,), on-hand after the
    day (T, k)). Exactly the sim's day when the state, demand, order and prices are the sim's."""
    from cogol_ros.envs import ReplaySource
    from cogol_ros.envs.inventory import MAX_ORDER, Z_TRAIN, InventoryVec

    k, lead = int(env_kwargs["num_skus"]), int(env_kwargs["lead_time"])
    state = np.asarray(state)[:, :k * (1 + lead)]  # on hand and pipeline (a cover action's forecast is not stock)
    env = InventoryVec(num_envs=len(state), z=np.asarray(Z_TRAIN[0]), autoreset=False, num_skus=k,
                       lead_time=lead, max_order=float(env_kwargs.get("max_order", MAX_ORDER)),
                       config=config, action="order_quantity", episode_length=1)
    # z only names a demand process, which the replay replaces; the plant step does not read it
    env.reset(seed=0, options={"situation_source": ReplaySource(situation[:, None, :], end="hold"),
                               "initial_state": state})
    obs, reward, _, _, info = env.step(orders)
    return info, reward, obs["state"][:, :k]


def _inventory_episode(ep: Episode, steps: list[int], env_kwargs: dict, config, config_source: str,
                       cmd_orders: np.ndarray | None,
                       notes: list[str]) -> tuple[dict[str, Any] | None, dict[str, np.ndarray]]:
    """(KPIs and checks or None, series for the figure) of one inventory episode."""
    from cogol_ros.deploy.contract import layout
    from cogol_ros.envs.inventory import BASE_COVER, COVER_ACTIONS, FORECAST_ALPHA, MAX_ORDER, order_for_action
    from cogol_ros.inventory.kpi import InventoryKPI

    lay = layout("inventory", **env_kwargs)
    spec = get_spec("inventory", **env_kwargs)
    k, lead = int(env_kwargs["num_skus"]), int(env_kwargs["lead_time"])
    series: dict[str, np.ndarray] = {}
    state = situation = None
    if steps:
        state = vectors(ep, "state", lay.joints, "position", steps)
        series["on_hand"] = state[:, :k]
    sit_stamps = sorted(ep.topics["situation"])
    if sit_stamps:
        situation = vectors(ep, "situation", lay.situation_names, "position", sit_stamps)
        series["demand"] = np.maximum(situation[:, :k], 0.0)
    computed = None
    if state is not None and ep.topics["action"]:
        actions = ep.topics["action"]
        mode = env_kwargs.get("action", "order_up_to")
        at = {stamp: i for i, stamp in enumerate(sit_stamps)}
        rows: list | None = []
        for t, s in enumerate(steps):
            if s not in actions:  # the sim applied its safe action: order nothing
                rows.append(np.zeros(k))
                continue
            a = np.clip(vectors(ep, "action", lay.action_joints, "effort", [s])[0], spec.action_low, spec.action_high)
            if mode in COVER_ACTIONS and s not in at:  # the cover's forecast needs that day's demand
                rows = None
                notes.append(f"episode {ep.tag!r}: no situation at step {s}: the orders of a days-of-cover action "
                             "cannot be computed from the bag")
                break
            rows.append(order_for_action(a, state[t:t + 1], situation[at[s]:at[s] + 1] if s in at else None, k,
                                         lead, float(env_kwargs.get("max_order", MAX_ORDER)), mode,
                                         float(env_kwargs.get("forecast_alpha", FORECAST_ALPHA)),
                                         float(env_kwargs.get("base_cover", BASE_COVER)))[0])
        computed = None if rows is None else np.asarray(rows).reshape(len(steps), k)
    if cmd_orders is not None and computed is not None and not np.allclose(cmd_orders, computed, rtol=0, atol=1e-9):
        sent = [(t, s) for t, s in enumerate(steps) if s in ep.topics["action"]]
        effort = vectors(ep, "action", lay.action_joints, "effort", [s for _, s in sent]) if sent else np.zeros((0, k))
        if sent and np.array_equal(cmd_orders[[t for t, _ in sent]], effort):
            notes.append(f"episode {ep.tag!r}: action_cmd carries the action's own values (the policy node's mirror "
                         "of its targets), not the orders placed: the orders are computed from the action and state")
            cmd_orders = None
    orders, source = (cmd_orders, "action_cmd") if cmd_orders is not None else (computed, "computed from action and state")
    if orders is not None:
        series["orders"] = orders
    why = [w for w, missing in (("state", state is None), ("situation", situation is None),
                                ("action or action_cmd", orders is None)) if missing]
    if not why and set(sit_stamps) != set(steps):
        why = [f"situation stamps matching the states ({len(set(sit_stamps) & set(steps))} of {len(steps)})"]
    if why:
        notes.append(f"episode {ep.tag!r}: no inventory KPIs: the bag has no {', '.join(why)}")
        return None, series
    info, reward, on_hand_after = inventory_days(state, situation, orders, env_kwargs, config)
    kpi = InventoryKPI(1, k)
    for t in range(len(steps)):
        kpi.add({key: v[t:t + 1] for key, v in info.items() if isinstance(v, np.ndarray)}, on_hand_after[t:t + 1])
    out: dict[str, Any] = {"kpis": {n: float(v[0]) for n, v in kpi.per_stream().items()},
                           "kpis_per_sku": {n: v[0].tolist() for n, v in kpi.per_sku().items()},
                           "orders_source": source}
    if computed is not None and cmd_orders is not None:
        diff = float(np.max(np.abs(computed - cmd_orders))) if len(steps) else 0.0
        out["orders_check"] = {"max_abs_diff_action_cmd_vs_computed": diff}
    rewards = ep.topics["reward"]
    if rewards:
        recorded = np.asarray([rewards[s].position[list(rewards[s].names).index("reward")] if s in rewards else np.nan
                               for s in steps])
        have = np.isfinite(recorded)
        diff = np.abs(reward[have] - recorded[have])
        worst = float(diff.max()) if diff.size else 0.0
        out["reward_check"] = {"max_abs_diff": worst, "days_compared": int(have.sum())}
        if diff.size and np.any(diff > REWARD_TOLERANCE * (1.0 + np.abs(recorded[have]))):
            bad = int(np.flatnonzero(have)[int(np.argmax(diff))])
            notes.append(f"episode {ep.tag!r}: the rebuilt days' rewards differ from the recorded ones (max "
                         f"|diff| {worst:.6g}, day {bad}): the prices ({config_source}) or the orders ({source}) "
                         "are not the sim's, so the KPIs are not the run's")
    return out, series


def _tracking_series(ep: Episode, steps: list[int], belief_names_: tuple[str, ...] | None) -> dict[str, np.ndarray]:
    from cogol_ros.deploy.contract import layout

    lay = layout("tracking")
    series: dict[str, np.ndarray] = {}
    if steps:
        series["robot_angle"] = np.unwrap(vectors(ep, "state", lay.joints, "position", steps)[:, 0])
    sit = sorted(ep.topics["situation"])
    if sit:
        c = vectors(ep, "situation", lay.situation_names, "position", sit)
        series["target_angle"] = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    if "robot_angle" in series and "target_angle" in series and len(series["robot_angle"]) == len(series["target_angle"]):
        # unwrapped separately, the two may start a lap apart: move the target by the whole laps that bring it
        # nearest the robot on average, so a robot on the target draws on it
        laps = np.round(np.mean(series["robot_angle"] - series["target_angle"]) / (2 * np.pi))
        series["target_angle"] = series["target_angle"] + 2 * np.pi * laps
    bel = sorted(ep.topics["belief"])
    if bel and belief_names_:
        series["belief"] = vectors(ep, "belief", belief_names_, "position", bel)
    return series


# -- a fleet run (issue 34): a company's series through one stack ---------------------------------------------------

FLEET_WORST = 10
"""Series the fleet report lists as the worst (lowest profit per scored day)."""


def is_fleet_bag(topics) -> bool:
    """A bag the fleet stack recorded (it has fleet_outcome)."""
    from cogol_ros.deploy.bag import resolve_topic

    return resolve_topic(topics, "fleet_outcome") is not None


def fleet_report(bag, series: str | None = None, worst: int = FLEET_WORST) -> tuple[dict[str, Any], dict[str, Any]]:
    """`cogol report` of a fleet bag: (the report, what its figure draws). From the bag alone: the series sets
    (`fleet_series`), each day's outcome per slot (`fleet_outcome`) and the sim's KPIs (`fleet_kpi`), rebuilt into
    the KPIs per series, per warehouse and in total (`fleet_contract.FleetKPIs`, the sim's own rule, checked
    against the last fleet_kpi message), the `worst` series by profit per scored day, and with `series` ("WH/SKU")
    that series day by day."""
    from cogol_ros.deploy.bag import bag_topics, iter_messages, resolve_topic
    from cogol_ros.deploy.contract import ContractError, parse_episode_event
    from cogol_ros.deploy.fleet_contract import (KPI_CHANNELS, OUTCOME_CHANNELS, FleetKPIs, SeriesSet, kpi_table,
                                                 read_batch)

    available = bag_topics(bag)
    topics = {t: resolve_topic(available, t) for t in ("fleet_series", "fleet_outcome", "fleet_kpi", "fleet_action",
                                                       "episode")}
    if topics["fleet_series"] is None:
        raise ReportError(f"{bag}: a fleet bag without fleet_series: which slot is which series is not recorded")
    key = {b: t for t, b in topics.items() if b is not None}
    sets: dict[int, SeriesSet] = {}
    days: dict[int, tuple[int, np.ndarray]] = {}
    safe: dict[int, np.ndarray] = {}
    last_kpi, events, notes = None, {}, []
    try:
        for m in iter_messages(bag, list(key), raw=True):
            t = key[m.topic]
            if t in ("fleet_series", "episode"):
                from rosbags.typesys import Stores, get_typestore

                text = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(m.msg, "std_msgs/msg/String").data
                if t == "fleet_series":
                    s = SeriesSet.from_json(text)
                    sets[s.version] = s
                else:
                    ev = parse_episode_event(text)
                    events[ev["event"]] = ev
                continue
            b = read_batch(m.msg, t)
            if t == "fleet_outcome":
                days[b.day] = (b.version, b.values[:, [b.channels.index(c) for c in OUTCOME_CHANNELS]].copy())
            elif t == "fleet_kpi":
                last_kpi = b
            else:
                safe[b.day] = b.values[:, 1].copy()
    except ContractError as e:
        raise ReportError(f"{bag}: {e}") from None
    if not days:
        raise ReportError(f"{bag}: no fleet_outcome message: no day was recorded")
    first = sets[min(sets)]
    ids, warehouses = first.ids, first.warehouses
    order = sorted(days)
    missing = [v for v, _ in days.values() if v not in sets]
    if missing:
        raise ReportError(f"{bag}: days of series set(s) v{sorted(set(missing))} whose fleet_series is not in the bag")
    if order != list(range(order[0], order[0] + len(order))):
        notes.append(f"days {order[0]}..{order[-1]}: {order[-1] - order[0] + 1 - len(order)} missing in the bag")
    n, d = len(ids), len(order)
    outcome = np.stack([days[k][1] for k in order])  # (D, N, channels)
    active = np.zeros((d, n), dtype=bool)
    for i, k in enumerate(order):
        active[i, list(sets[days[k][0]].active)] = True
    kpis = FleetKPIs(n, first.warehouse_of(), len(warehouses), int(first.info.get("warmup", 0)))
    prev = np.zeros(n, dtype=bool)
    for i in range(d):
        joined = active[i] & ~prev
        if joined.any():
            kpis.join(np.flatnonzero(joined))
        kpis.add(np.flatnonzero(active[i]), {c: outcome[i, :, j] for j, c in enumerate(OUTCOME_CHANNELS)})
        prev = active[i]
    rows = kpis.rows()
    table = kpi_table(rows, ids, warehouses)
    if last_kpi is not None and last_kpi.day == order[-1]:
        sim = last_kpi.values[:, [last_kpi.channels.index(c) for c in KPI_CHANNELS]]
        if sim.shape == rows.shape and not np.allclose(sim, rows, rtol=1e-9, atol=1e-9):
            notes.append("the KPIs rebuilt from the outcomes differ from the sim's last fleet_kpi: outcomes are missing")
    scored = [(sid, k) for sid, k in table["series"].items() if k["days"] > 0]
    ranked = sorted(scored, key=lambda item: item[1]["profit_per_day"])[:max(int(worst), 0)]
    report: dict[str, Any] = {
        "kind": "fleet", "bag": str(bag), "days": d, "first_day": order[0], "series": n,
        "series_versions": len(sets), "joined": int(sum(len(s.joined) for s in sets.values()) - len(first.joined)),
        "left": int(sum(len(s.left) for s in sets.values())), "economics": first.info,
        "total": table["total"], "warehouses": table["warehouses"],
        "worst": [{"id": sid, **k} for sid, k in ranked],
        "safe_orders_by_agent": int(sum(v[active[i]].sum() for i, v in enumerate(safe[k] for k in order if k in safe))),
        "end_event": events.get("end"), "notes": notes}
    series_of = None
    if series is not None:
        if series not in ids:
            near = [i for i in ids if i.startswith(series.split("/")[0] + "/")][:5] or list(ids[:5])
            raise ReportError(f"{bag}: no series {series!r} in the fleet (e.g. {', '.join(near)})")
        j = ids.index(series)
        on = active[:, j]
        series_of = {"id": series, "kpi": table["series"][series], "active": on.tolist(),
                     "day_index": [order[i] for i in np.flatnonzero(on)],
                     "days": {c: outcome[on, j, k].tolist() for k, c in enumerate(OUTCOME_CHANNELS)}}
        report["one_series"] = series_of
    draw = {"profit_per_day": (outcome[:, :, OUTCOME_CHANNELS.index("profit")] * active).sum(1),
            "demand": (outcome[:, :, OUTCOME_CHANNELS.index("demand")] * active).sum(1),
            "sales": (outcome[:, :, OUTCOME_CHANNELS.index("sales")] * active).sum(1),
            "active": active.sum(1), "one": series_of}
    return report, draw


def plot_fleet(report: dict[str, Any], draw: dict[str, Any], path) -> None:
    """The fleet figure: the company's profit and fill rate by day, each warehouse's KPIs, the worst series; with
    one series asked for, its stock, orders, demand and sales by day."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    one = draw["one"]
    fig, axes = plt.subplots(2 if one else 1, 3, figsize=(15, 7 if one else 3.6), squeeze=False)
    ax = axes[0, 0]
    x = np.arange(report["first_day"], report["first_day"] + report["days"])
    ax.plot(x, draw["profit_per_day"], lw=1, label="profit")
    ax2 = ax.twinx()
    fill = np.divide(np.cumsum(draw["sales"]), np.cumsum(draw["demand"]), out=np.ones(len(x)),
                     where=np.cumsum(draw["demand"]) > 0)
    ax2.plot(x, fill, "g--", lw=1, label="fill rate to date (warm-up days too)")
    ax2.set_ylim(0, 1.05)
    ax.set(title=f"{report['series']} series: profit a day (all series)", xlabel="day")
    ax.legend(loc="lower left", fontsize=7)
    ax2.legend(loc="lower right", fontsize=7)
    ax = axes[0, 1]
    names = list(report["warehouses"])
    xs = np.arange(len(names))
    ax.bar(xs, [report["warehouses"][w]["profit_per_day"] for w in names])
    for xi, w in zip(xs, names):
        ax.text(xi, report["warehouses"][w]["profit_per_day"], f"{report['warehouses'][w]['fill_rate']:.2f}",
                ha="center", va="bottom", fontsize=7)
    ax.set(title="profit per day by warehouse (label: fill rate)", xticks=xs)
    ax.set_xticklabels(names, rotation=30, fontsize=7)
    ax = axes[0, 2]
    worst = report["worst"]
    if worst:
        ax.barh(np.arange(len(worst)), [w["profit_per_day"] for w in worst])
        ax.set_yticks(np.arange(len(worst)))
        ax.set_yticklabels([w["id"] for w in worst], fontsize=6)
        ax.invert_yaxis()
        ax.set(title=f"the {len(worst)} worst series: profit per day")
    else:
        omitted(ax, "no series has a scored day (all still in warm-up)")
    if one:
        days = np.asarray(one["day_index"])
        v = one["days"]
        axes[1, 0].plot(days, v["on_hand"], lw=1)
        axes[1, 0].set(title=f"{one['id']}: on hand at the day's end", xlabel="day")
        axes[1, 1].bar(days, v["ordered"], width=1.0)
        axes[1, 1].set(title=f"{one['id']}: orders placed", xlabel="day")
        axes[1, 2].plot(days, v["demand"], lw=1, label="demand")
        axes[1, 2].plot(days, v["sales"], lw=1, label="sales")
        axes[1, 2].legend(fontsize=7)
        axes[1, 2].set(title=f"{one['id']}: demand and sales", xlabel="day")
    fig.suptitle(f"fleet run: {report['bag']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def print_fleet(r: dict[str, Any]) -> None:
    """The fleet report's page as `cogol report` prints it."""
    f = r["fleet"]

    def line(k: dict) -> str:
        return (f"profit {k['profit']:.1f} ({k['profit_per_day']:.2f} a day), fill rate {k['fill_rate']:.3f}, "
                f"lost units {k['lost_units']:.0f}, stock value {k['stock_value']:.1f} units")
    print(f"{f['bag']}: fleet of {f['series']} series in {len(f['warehouses'])} warehouses, {f['days']} days "
          f"({f['joined']} joined, {f['left']} left later)")
    print(f"  total: {line(f['total'])}")
    for name, k in f["warehouses"].items():
        print(f"  {name}: {line(k)}")
    for w in f["worst"][:5]:
        print(f"  worst {w['id']}: {line(w)}")
    one = f.get("one_series")
    if one:
        print(f"  series {one['id']}: {line(one['kpi'])}; {sum(one['active'])} active days")
    for n in f["notes"]:
        print(f"  note: {n}")
