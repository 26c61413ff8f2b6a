"""The fleet agent node: ONE agent file for every series of a company, each series its own stream, one batch a day.

A managed (lifecycle) node, as the policy node. Configure loads the agent file (`agent:=FILE`: a lost-sales rule
file or learned checkpoint, `cogol_ros.inventory.agent_files`) and checks it acts on the lost-sales state;
activate subscribes `fleet_series` (transient local) and `fleet_state` and advertises `fleet_action`. The first series
set allocates one stream per slot (`cogol_ros.inventory.fleet.FleetAgent`, the very object the offline
`fleet_replay` steps, so a run through the stack orders what the backtest orders); a later version resets the
streams of the slots that joined and frees those that left, without a restart. A batch of a version not heard yet
waits for its series set (topics are not ordered with each other).

Each `fleet_state` batch (layout: `cogol_ros.deploy.fleet_contract`) is answered with one `fleet_action` batch of the
same version and day: the order per slot and a safe flag. A slot whose row is non-finite or negative is held on the
safe order (its row replaced by a cold one for the agent's step, logged and counted); a batch the agent cannot step
at all gets the safe order everywhere; no NaN is ever published. Inactive slots order nothing.

    python -m policy_node.fleet_agent --ros-args -p agent:=cogol_ros/assets/lost_sales_scaled.safetensors
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

import sys
import time
from dataclasses import dataclass

import numpy as np

from cogol_ros.deploy.contract import Rejected
from cogol_ros.deploy.fleet_contract import ACTION_CHANNELS, SeriesSet, bad_rows, pack_batch, read_batch
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.managed import ManagedNode
from node_runtime.params import declare_config
from node_runtime.process import run_node
from node_runtime.startup import MatchedPublisher, parse_wait_for

WAIT_FOR_DOC = "Subscriber counts of fleet_action to wait for before the first orders go out, e.g. 'fleet_action:2'."


@dataclass(frozen=True)
class FleetAgentConfig:
    """The fleet agent node's parameters."""

    agent: str = ""
    """The agent file every series runs: a lost-sales rule file (.json) or learned checkpoint (.safetensors)."""
    threads: int = 1
    """Intra-op threads of torch for a learned agent (one: the sim and the agent share the machine; more threads
    than free cores made a day 30x slower here)."""
    autostart: bool = True
    """Configure and activate at start (true), or wait unconfigured for `ros2 lifecycle set` (false)."""

    RANGES = {"threads": (1, 256)}

    def __post_init__(self):
        if not self.agent:
            raise ValueError("parameter agent is required: --ros-args -p agent:=/path/agent.safetensors")

    @classmethod
    def from_params(cls, p: dict) -> "FleetAgentConfig":
        return cls(**p)


def fleet_agent(agent, capacity: int):
    """The agent's streams for `capacity` slots: the library's `FleetAgent` (what `fleet_replay` steps: the same
    blocks of series for slot j = series j of the company)."""
    from cogol_ros.inventory.fleet import FleetAgent

    return FleetAgent(agent, capacity)


class FleetAgentNode(ManagedNode):
    def __init__(self, **node_kwargs):
        super().__init__("fleet_agent", **node_kwargs)
        self.cfg = declare_config(self, FleetAgentConfig, extra={"wait_for": ("", WAIT_FOR_DOC)})
        self._want = parse_wait_for(self.get_parameter("wait_for").value, ("fleet_action",))
        self._diag = Diagnostics(self, "fleet_agent")
        self._diag.values["lifecycle"] = "unconfigured"
        self._subs, self._pub = [], None
        self.streams = self.series = self._pending = None
        self.step_ms: list[float] = []
        """Milliseconds of each day's agent step (what bench/bench_fleet.py reads)."""
        self.autostart()

    # -- lifecycle -------------------------------------------------------------------------------
    def _configure(self):
        from cogol_ros.inventory.agent_files import load_agent_file

        one = load_agent_file(self.cfg.agent)
        if "torch" in sys.modules:  # a learned agent: its batch on the threads it is given
            sys.modules["torch"].set_num_threads(self.cfg.threads)
        names = tuple(one.spec.state_names) + tuple(one.spec.situation_names)
        if one.meta.get("env") != "lost_sales" or "onhand" not in names:
            raise ValueError(f"{self.cfg.agent}: not a lost-sales agent (its state: {list(names)[:4]}...): a fleet "
                             "runs lost-sales agents")
        self._names, self._state_dim = names, int(one.spec.state_dim)
        self._safe = float(np.asarray(one.safe_action).ravel()[0])
        self._agent = one
        self._diag.values["agent"] = getattr(one, "algo", "?")
        self.streams = self.series = self._pending = None

    def _activate(self):
        self._subs = [self.create_subscription(msg_type("fleet_series"), "fleet_series", self._on_series,
                                               qos("fleet_series")),
                      self.create_subscription(msg_type("fleet_state"), "fleet_state", self._on_state,
                                               subscriber_qos("fleet_state"), raw=True,
                                               event_callbacks=self._diag.lost_events("fleet_state"))]
        self._pub = MatchedPublisher(self, msg_type("fleet_action"), "fleet_action", qos("fleet_action"),
                                     self._want.get("fleet_action", 0))

    def _deactivate(self):
        for sub in self._subs:
            self.destroy_subscription(sub)
        if self._pub is not None:
            self._pub.destroy()
        self._subs, self._pub = [], None

    def _cleanup(self):
        self.streams = self.series = self._pending = self._agent = None

    def _lifecycle_changed(self, label: str):
        self._diag.values["lifecycle"] = label

    # -- the series set --------------------------------------------------------------------------
    def _on_series(self, msg):
        try:
            s = SeriesSet.from_json(msg.data)
        except Rejected as e:
            return self._diag.reject("fleet_series", e)
        if s.channels != self._names:
            self._diag.error = (f"the fleet sim's channels {list(s.channels)[:4]}... are not the agent's "
                                f"{list(self._names)[:4]}... ({len(s.channels)} against {len(self._names)}): "
                                "give the sim this agent's max_lead_time")
            return self.refuse(self._diag.error)
        old = self.series
        if old is not None and s.version <= old.version:
            return  # a transient-local replay of one already applied
        if old is None or s.capacity != old.capacity or s.ids != old.ids or s.version != old.version + 1:
            if old is not None:
                self.get_logger().warning(f"series set v{s.version} after v{old.version} (a gap or other slots): "
                                          f"fresh streams for all {s.capacity} slots")
            self.streams = fleet_agent(self._agent, s.capacity)
            self.streams.join(np.asarray(s.active, dtype=np.int64))
        else:
            if s.left:
                self.streams.leave(np.asarray(s.left, dtype=np.int64))
            if s.joined:
                self.streams.join(np.asarray(s.joined, dtype=np.int64))
        self.series = s
        self._active = np.asarray(s.active, dtype=np.int64)
        self._inactive = np.ones(s.capacity, dtype=bool)
        self._inactive[self._active] = False
        self._diag.values.update(version=s.version, series_active=len(s.active), capacity=s.capacity)
        self._diag.count("series_sets")
        pending, self._pending = self._pending, None
        if pending is not None:
            self._take(pending)

    # -- the batch -------------------------------------------------------------------------------
    def _on_state(self, data: bytes):
        try:
            b = read_batch(data, "fleet_state", self._names)
        except Rejected as e:
            return self._diag.reject("fleet_state", e)
        self._diag.count("msgs_fleet_state")
        self._take(b)

    def _take(self, b):
        if self.series is None or b.version > self.series.version:
            self._pending = b  # its series set is on its way
            return
        if b.version < self.series.version or b.values.shape[0] != self.series.capacity:
            return self._diag.reject("fleet_state", Rejected("stale", f"fleet_state: v{b.version} day {b.day} is "
                                                                      f"not of series set v{self.series.version}"))
        self._answer(b)

    def _answer(self, b):
        t0 = time.perf_counter()
        values, act = b.values, self._active
        safe = np.zeros(values.shape[0])
        bad = bad_rows(values, act)
        if len(bad):
            values = self._cold_rows(values, bad)
            safe[bad] = 1.0
            self._diag.problem("held_rows", f"fleet_state day {b.day}: {len(bad)} series with non-finite or negative "
                               f"values ({self._ids(bad)}): held on the safe order", n=len(bad))
        try:
            orders = np.asarray(self.streams.step(values[:, :self._state_dim], values[:, self._state_dim:]),
                                dtype=np.float64).reshape(-1)
        except (ValueError, FloatingPointError) as e:  # the whole batch: the safe order everywhere
            self._diag.problem("safe_batches", f"fleet_state day {b.day}: the agent refused the batch ({e}): the "
                                               "safe order for every series")
            orders = np.full(values.shape[0], self._safe)
            safe[act] = 1.0
        with np.errstate(invalid="ignore"):
            wrong = ~np.isfinite(orders) | (orders < 0)
        if wrong.any():
            safe[wrong & ~self._inactive] = 1.0
            self._diag.problem("safe_orders_nonfinite", f"fleet_state day {b.day}: {int(wrong.sum())} orders "
                               "non-finite or negative: the safe order", n=int(wrong.sum()))
        orders = np.where(safe > 0, self._safe, orders)
        orders[self._inactive] = 0.0
        self._pub.publish(pack_batch(b.version, b.day, ACTION_CHANNELS, np.column_stack([orders, safe])))
        self.step_ms.append((time.perf_counter() - t0) * 1e3)
        self._diag.latency.add(self.step_ms[-1] * 1e-3)
        self._diag.count("msgs_fleet_action")
        self._diag.count("safe_orders", int(safe[act].sum()))

    def _cold_rows(self, values: np.ndarray, bad: np.ndarray) -> np.ndarray:
        """`values` with the `bad` rows replaced by a cold start (nothing on hand or in transit, no sales, an empty
        shelf: a flag that teaches an estimate nothing) at a good row's lead time, prices and cycle."""
        out = values.copy()
        good = np.setdiff1d(self._active, bad)
        s = self._state_dim
        ref = out[good[0]] if len(good) else np.zeros(out.shape[1])
        row = np.zeros(out.shape[1])
        row[s - 3:s] = ref[s - 3:s] if len(good) else (0.0, 1.0, 1.0)
        row[s + 1] = 1.0  # stockout
        row[s + 2] = ref[s + 2] if len(good) else 1.0  # cycle length
        out[bad] = row
        return out

    def _ids(self, slots) -> str:
        ids = [self.series.ids[j] for j in slots[:5]]
        return ", ".join(ids) + (f" and {len(slots) - 5} more" if len(slots) > 5 else "")


def main(args=None):
    run_node("fleet_agent", FleetAgentNode, args, start_errors=(ValueError, TypeError, OSError))


if __name__ == "__main__":
    main()
