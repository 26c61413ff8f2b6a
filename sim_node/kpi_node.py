"""The KPI node: live warehouse KPIs of an inventory sim, per SKU, on `kpi` and on /diagnostics.

Subscribes `warehouse` (the sim's per-SKU terms of each day) and `reward` (the day's money terms), pairs
them by stamp and feeds `cogol_ros.inventory.kpi.InventoryKPI` day by day (`sim_node.kpis.LiveKPI`), starting afresh
at each new episode tag; after every day it publishes the episode's KPIs so far on `kpi` (JointState, names
`sim_node.kpis.kpi_names`: fill rate and cycle service level per SKU, then profit, fill rate, cycle service
level and mean on hand pooled over the SKUs, and the episode's days counted) stamped with the day's step
stamp and episode tag, and shows the same values on /diagnostics (with `episode`, and `days_total` over the run).

    python -m sim_node.kpi_node --ros-args -r __ns:=/cogol -p env_kwargs:="'{\"num_skus\": 2}'"
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

from dataclasses import dataclass, field
from typing import Any

from rclpy.node import Node

from cogol_ros.deploy.contract import Rejected
from cogol_ros.envs import get_spec, resolve_env
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.messages import header, stamp_ns
from node_runtime.params import declare_config
from node_runtime.process import run_node
from sim_node.kpis import LiveKPI, kpi_names, read_money, read_warehouse
from sim_node.loop import parse_json_object


WAREHOUSE_ENVS = ("inventory", "lost_sales")
"""The envs whose sim publishes the `warehouse` terms this node reads."""


@dataclass(frozen=True)
class KPINodeConfig:
    """The KPI node's parameters (read-only)."""

    env: str = "inventory"
    """The sim's env: a warehouse (inventory, or lost_sales: one SKU)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor arguments of the sim's env, a JSON object (inventory's num_skus sets the names)."""

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> KPINodeConfig:
        env, env_kwargs = resolve_env(params.get("env", cls.env),  # the old spelling: inventory, model=lost_sales
                                      parse_json_object(params.get("env_kwargs"), "env_kwargs"))
        if env not in WAREHOUSE_ENVS:
            raise ValueError(f"env must be one of {', '.join(WAREHOUSE_ENVS)} (the KPIs are a warehouse's), got {env!r}")
        cfg = cls(env=env, env_kwargs=env_kwargs)
        get_spec(env, **cfg.env_kwargs)  # ValueError for kwargs the env refuses
        return cfg

    @property
    def num_skus(self) -> int:
        return get_spec(self.env, **self.env_kwargs).action_dim


class KPINode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("kpi_node", **node_kwargs)
        self.cfg = declare_config(self, KPINodeConfig)
        self.k = self.cfg.num_skus
        self.live = LiveKPI(self.k)
        self._names = kpi_names(self.k)
        self._diag = Diagnostics(self, "kpi")
        self._diag.counters.update(msgs_warehouse=0, msgs_reward=0, days_total=0)
        self._pub = self.create_publisher(msg_type("kpi"), "kpi", qos("kpi"))
        for topic in ("warehouse", "reward"):
            self.create_subscription(msg_type(topic), topic, getattr(self, f"_on_{topic}"), subscriber_qos(topic),
                                     event_callbacks=self._diag.lost_events(topic))

    def _on_warehouse(self, msg):
        self._offer("warehouse", msg, lambda: read_warehouse(msg.name, msg.position, self.k))

    def _on_reward(self, msg):
        self._offer("reward", msg, lambda: read_money(msg.name, msg.position))

    def _offer(self, topic, msg, read):
        try:
            values = self.live.offer(topic, stamp_ns(msg.header), msg.header.frame_id, read())
        except Rejected as e:
            return self._diag.reject(topic, e)
        self._diag.count(f"msgs_{topic}")
        if values is None:
            return
        self._diag.count("days_total")
        self._pub.publish(msg_type("kpi")(header=header(stamp_ns(msg.header), msg.header.frame_id),
                                          name=self._names, position=[values[n] for n in self._names]))
        self._diag.values.update(values, episode=msg.header.frame_id)  # days: of this episode; days_total: run


def main(args=None):
    run_node("kpi_node", KPINode, args, start_errors=(ValueError, KeyError, TypeError))


if __name__ == "__main__":
    main()
