"""The fleet sim node: a company's series (thousands of warehouse x SKU) stepped day by day as one batch.

Lockstep, as the one-warehouse sim: it publishes the day's series set where it changed (`fleet_series`, transient
local: the slot ids, which are active, the channel names), then the batch of every slot's state and situation
(`fleet_state`, layout `cogol_ros.deploy.fleet_contract`), waits for the orders of that very version and day
(`fleet_action`) and, with `demand_source:=feed`, for the day's `fleet_demand`; steps the plant (`sim_node.fleet_loop`)
and publishes the day's terms (`fleet_outcome`), the KPIs to date per series, warehouse and in total (`fleet_kpi`, and
on /diagnostics the totals and each warehouse's), then opens the next day. A day that waits `action_timeout` seconds
goes out with the safe order everywhere (counted). A feed row that is bad for one series holds that series for the
day (`held`, logged); an order row that is not a whole number >= 0 holds its series too; no other series is touched.
At the end it publishes an `episode` end event (return = total profit, steps = days) and exits 0 once the last
messages are acknowledged (the end event also says how long the days took: `step_ms`, state out to orders in,
p50/p99 over the days).

    python -m sim_node.fleet_sim --ros-args -p fleet:=company.csv -p wait_for:="fleet_state:1"
    python -m sim_node.fleet_sim --ros-args -p fleet:=generate:3,200,120,0,5,5
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import time

import numpy as np
from rclpy.node import Node
from rclpy.task import Future

from cogol_ros.deploy.contract import Rejected, episode_event, ns_to_stamp
from cogol_ros.deploy.fleet_contract import (ACTION_CHANNELS, DEMAND_CHANNELS, KPI_CHANNELS, OUTCOME_CHANNELS,
                                             bad_rows, kpi_table, pack_batch, read_batch)
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.flush import FLUSH_TIMEOUT, wait_all_acked
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import WaitLog, parse_wait_for
from sim_node.fleet_loop import FleetLoop, FleetSimConfig

OUT = ("fleet_series", "fleet_state", "fleet_outcome", "fleet_kpi", "episode")
WAIT_FOR_DOC = "Subscriber counts to wait for before the first day, e.g. 'fleet_state:1,fleet_outcome:1'."
SHOWN_IDS = 5
"""Series ids a log line or a diagnostics value lists before '...'."""


class FleetSimNode(Node):
    def __init__(self, company=None, **node_kwargs):
        """`company`: a `CompanyHistory` to run instead of reading the `fleet` parameter's (a test or a benchmark
        that builds the nodes in its own process; `fleet` is then only its name)."""
        super().__init__("fleet_sim", **node_kwargs)
        self.cfg = declare_config(self, FleetSimConfig, extra={"wait_for": ("", WAIT_FOR_DOC)})
        self._want = parse_wait_for(self.get_parameter("wait_for").value, OUT)
        self._diag = Diagnostics(self, "fleet_sim")
        self.loop = FleetLoop(self.cfg, company)
        self._diag.counters.update(dict.fromkeys(("days", "timeouts", "safe_orders", "held_slot_days"), 0))
        self._pubs = {t: self.create_publisher(msg_type(t), t, qos(t)) for t in OUT}
        self._action_sub = self.create_subscription(msg_type("fleet_action"), "fleet_action", self._on_action,
                                                    subscriber_qos("fleet_action"), raw=True,
                                                    event_callbacks=self._diag.lost_events("fleet_action"))
        self._feed = self.cfg.demand_source == "feed"
        self._demand_sub = self.create_subscription(msg_type("fleet_demand"), "fleet_demand", self._on_demand,
                                                    subscriber_qos("fleet_demand"), raw=True) if self._feed else None
        self._channels = self.loop.state_names + self.loop.situation_names
        self._tag = f"fleet.{time.time_ns() // 1_000_000 % 36 ** 6:x}"
        self._orders: tuple[np.ndarray, np.ndarray] | None = None
        self._demand: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._opened = 0.0
        self.finished = Future()
        self.step_times: list[float] = []
        """Seconds from a day's state out to its orders in (what bench/bench_fleet.py reads)."""
        self._t0 = time.monotonic()
        self._start_wait = WaitLog(self.get_logger(), "first day")
        self._deadline = self.create_timer(self.cfg.action_timeout, self._on_deadline, autostart=False)
        self._starter = self.create_timer(0.02, self._on_start)

    # -- start ---------------------------------------------------------------------------------------
    def _missing(self) -> list[str]:
        need = []
        if self._pubs["fleet_state"].get_subscription_count() == 0 or self._action_sub.get_publisher_count() == 0:
            need.append("an active fleet agent (a fleet_state subscriber and a fleet_action publisher)")
        if self._feed and self._demand_sub.get_publisher_count() == 0:
            need.append("a fleet_demand publisher (demand_source:=feed)")
        need += [f"{n} subscribers of {t}" for t, n in self._want.items()
                 if self._pubs[t].get_subscription_count() < n]
        return need

    def _on_start(self):
        need = self._missing()
        timed_out = self.cfg.start_timeout > 0 and time.monotonic() - self._t0 >= self.cfg.start_timeout
        if need and not timed_out:
            return self._start_wait.waiting("; ".join(need))
        self._starter.cancel()
        self._start_wait.done()
        self.get_logger().info(f"{self.loop.capacity} series, {self.loop.days} days from {self.loop.date(0)}")
        self._event("begin", fleet=True, series=self.loop.capacity, days=self.loop.days,
                    warehouses=list(self.loop.company.warehouses))
        self._open_day()

    # -- the loop ------------------------------------------------------------------------------------
    def _open_day(self):
        series, batch = self.loop.open_day()
        if series is not None:
            self._pubs["fleet_series"].publish(self._msg("fleet_series", series.to_json()))
            self._diag.values.update(version=series.version, series_active=len(series.active))
            if series.joined or series.left:
                self.get_logger().info(f"day {series.day} ({series.info['date']}): series set v{series.version}, "
                                       f"{len(series.joined)} joined, {len(series.left)} left, "
                                       f"{len(series.active)} active")
        self._orders = None
        self._opened = time.perf_counter()
        self._pubs["fleet_state"].publish(pack_batch(self.loop.version, self.loop.day, self._channels, batch))
        self._deadline.reset()

    def _advance(self, forced: bool = False):
        day = self.loop.day
        have_demand = not self._feed or day in self._demand
        if not forced and (self._orders is None or not have_demand):
            return
        self._deadline.cancel()
        held: list[np.ndarray] = []
        orders = None
        if self._orders is None:
            self._diag.count("timeouts")
            self.get_logger().warning(f"day {day}: no orders within {self.cfg.action_timeout:g} s: the safe order "
                                      "for every series")
        else:
            orders, agent_safe = self._orders
            self._diag.count("safe_orders", int(agent_safe[self.loop.active_idx].sum()))
            held.append(self._check_orders(orders))
        demand = None
        if self._feed:
            if day in self._demand:
                demand, bad = self._demand.pop(day)
                held.append(bad)
            else:  # no feed for the day: nothing known was sold anywhere
                held.append(self.loop.active_idx)
                self._diag.problem("feed_gaps", f"day {day}: no fleet_demand within {self.cfg.action_timeout:g} s: "
                                                "every series held")
        hold = np.unique(np.concatenate(held)) if held else np.zeros(0, dtype=np.int64)
        self._diag.count("held_slot_days", int(len(hold)))
        out = self.loop.close_day(orders, demand, hold)
        self._diag.count("days")
        self._publish_day(day, out)
        if self.loop.finished:
            return self._finish()
        self._open_day()

    def _check_orders(self, orders: np.ndarray) -> np.ndarray:
        """Active slots whose order is no whole number >= 0: held on the safe order (logged)."""
        act = self.loop.active_idx
        bad = bad_rows(orders[:, None], act)
        with np.errstate(invalid="ignore"):
            frac = act[np.isfinite(orders[act]) & (orders[act] != np.rint(orders[act]))]
        bad = np.union1d(bad, frac)
        if len(bad):
            self._diag.problem("rejected_fleet_action_rows", f"day {self.loop.day}: orders of "
                               f"{self._ids(bad)} are not whole numbers >= 0: held on the safe order", n=len(bad))
        return bad

    def _publish_day(self, day: int, out: dict[str, np.ndarray]):
        v = self.loop.version
        self._pubs["fleet_outcome"].publish(pack_batch(v, day, OUTCOME_CHANNELS,
                                                       np.column_stack([out[k] for k in OUTCOME_CHANNELS])))
        rows = self.loop.kpis.rows()
        self._pubs["fleet_kpi"].publish(pack_batch(v, day, KPI_CHANNELS, rows))
        table = kpi_table(rows, self.loop.ids, self.loop.company.warehouses)
        vals = self._diag.values
        vals.update(day=day, date=self.loop.date(day))
        for k in ("profit", "profit_per_day", "fill_rate", "lost_units", "stock_value"):
            vals[f"total.{k}"] = table["total"][k]
        for name, row in table["warehouses"].items():
            for k in ("profit", "fill_rate", "lost_units", "stock_value"):
                vals[f"{name}.{k}"] = row[k]

    def _finish(self):
        total = kpi_table(self.loop.kpis.rows(), self.loop.ids, self.loop.company.warehouses)["total"]
        self.get_logger().info(f"ran {self.loop.days} days of {self.loop.capacity} series: profit {total['profit']:.1f}, "
                               f"fill rate {total['fill_rate']:.3f}")
        times = np.asarray(self.step_times) * 1e3
        step_ms = {"p50": float(np.percentile(times, 50)), "p99": float(np.percentile(times, 99)),
                   "n": int(times.size)} if times.size else {"p50": None, "p99": None, "n": 0}
        self._event("end", steps=self.loop.days, safe_actions=self._diag.counters["held_slot_days"], step_ms=step_ms,
                    safe_actions_by={"sim": self._diag.counters["held_slot_days"],
                                     "policy": self._diag.counters["safe_orders"]},
                    kpi=total, **{"return": total["profit"]})
        self.finished.set_result(True)

    def _on_deadline(self):
        self._deadline.cancel()
        if not self.finished.done():
            self._advance(forced=True)

    # -- messages in ---------------------------------------------------------------------------------
    def _on_action(self, data: bytes):
        try:
            b = read_batch(data, "fleet_action", ACTION_CHANNELS, rows=self.loop.capacity)
            if (b.version, b.day) != (self.loop.version, self.loop.day) or self._orders is not None:
                raise Rejected("stale", f"fleet_action: orders of v{b.version} day {b.day}, awaiting "
                                        f"v{self.loop.version} day {self.loop.day}")
        except Rejected as e:
            return self._diag.reject("fleet_action", e)
        self.step_times.append(time.perf_counter() - self._opened)
        self._diag.latency.add(self.step_times[-1])
        self._diag.count("msgs_fleet_action")
        self._orders = (b.values[:, 0].copy(), b.values[:, 1] > 0.5)
        self._advance()

    def _on_demand(self, data: bytes):
        try:
            b = read_batch(data, "fleet_demand", DEMAND_CHANNELS, rows=self.loop.capacity)
            if b.day < self.loop.day or b.day in self._demand:
                raise Rejected("stale", f"fleet_demand: day {b.day} again or past (now day {self.loop.day})")
        except Rejected as e:
            return self._diag.reject("fleet_demand", e)
        self._diag.count("msgs_fleet_demand")
        demand = b.values[:, 0].copy()
        active = np.flatnonzero(np.asarray(self.loop.company.active[min(b.day, self.loop.days - 1)], dtype=bool))
        bad = bad_rows(demand[:, None], active)
        with np.errstate(invalid="ignore"):
            bad = np.union1d(bad, active[np.isfinite(demand[active]) & (demand[active] != np.rint(demand[active]))])
        if len(bad):
            self._diag.problem("rejected_fleet_demand_rows", f"fleet_demand day {b.day}: {self._ids(bad)}: not a whole "
                               "number >= 0: held on the safe order for the day", n=len(bad))
            self._diag.values["last_held"] = self._ids(bad)
        demand[bad] = 0.0
        self._demand[b.day] = (demand, bad)
        self._advance()

    # -- helpers -------------------------------------------------------------------------------------
    def _ids(self, slots) -> str:
        ids = [self.loop.ids[j] for j in slots[:SHOWN_IDS]]
        return ", ".join(ids) + (f" and {len(slots) - SHOWN_IDS} more" if len(slots) > SHOWN_IDS else "")

    def _msg(self, topic: str, data: str):
        return msg_type(topic)(data=data)

    def _event(self, event: str, **fields):
        stamp = ns_to_stamp(time.time_ns())
        self._pubs["episode"].publish(self._msg("episode", episode_event(event, self._tag, stamp, **fields)))

    def flush(self, timeout: float = FLUSH_TIMEOUT):
        """Wait until subscribers have the last outcome, KPIs and end event, then the final diagnostics."""
        late = wait_all_acked({t: self._pubs[t] for t in ("fleet_outcome", "fleet_kpi", "episode")}, timeout)
        if late:
            self.get_logger().warning(f"exiting with unacknowledged messages on {', '.join(late)}")
        self._diag.publish()
        self._diag.wait_for_all_acked(0.5)


def main(args=None):
    run_node("fleet_sim", FleetSimNode, args, start_errors=(ValueError, KeyError, OSError),
             finished=lambda node: node.finished, on_finished=lambda node: node.flush())


if __name__ == "__main__":
    main()
