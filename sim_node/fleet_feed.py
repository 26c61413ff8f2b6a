"""The fleet feed node: a company's history replayed as each day's demand (`fleet_demand`), for a fleet sim that
takes its demand from outside (`demand_source:=feed`), as a company's ERP or data platform would send it.

Paced by the sim: when it hears the day's `fleet_state` it publishes that day's demand of every slot (the replay's
demand of `cogol_ros.inventory.fleet.fleet_demand`: the sold-out days imputed), in the layout of
`cogol_ros.deploy.fleet_contract`. The company is the same `fleet` parameter the sim reads, so the slots agree.

    python -m sim_node.fleet_feed --ros-args -p fleet:=company.csv
"""
from __future__ import annotations

if __name__ == "__main__":  # run as a program: a stop signal while the imports below load is a quiet exit
    from node_runtime.process import install_stop_signals

    install_stop_signals()

from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from cogol_ros.deploy.contract import Rejected
from cogol_ros.deploy.fleet_contract import DEMAND_CHANNELS, pack_batch, read_batch
from msgs_doc.ros import msg_type, qos, subscriber_qos
from node_runtime.diagnostics import Diagnostics
from node_runtime.params import declare_config
from node_runtime.process import run_node


@dataclass(frozen=True)
class FleetFeedConfig:
    """The fleet feed node's parameters."""

    fleet: str = ""
    """The company: a CSV (`cogol_ros.data.company.company_history`) or generate:W,S,D[,SEED[,JOINS[,LEAVES]]]."""

    def __post_init__(self):
        if not self.fleet:
            raise ValueError("parameter fleet is required: the company the fleet sim runs")

    @classmethod
    def from_params(cls, p: dict) -> "FleetFeedConfig":
        return cls(**p)


class FleetFeedNode(Node):
    def __init__(self, company=None, **node_kwargs):
        from cogol_ros.inventory.fleet import fleet_demand
        from sim_node.fleet_loop import load_company

        super().__init__("fleet_feed", **node_kwargs)
        self.cfg = declare_config(self, FleetFeedConfig)
        self.company = company if company is not None else load_company(self.cfg.fleet)
        self.demand = np.ascontiguousarray(fleet_demand(self.company)[0].T, dtype=np.float64)  # (D, N)
        self._diag = Diagnostics(self, "fleet_feed")
        self._pub = self.create_publisher(msg_type("fleet_demand"), "fleet_demand", qos("fleet_demand"))
        self._sub = self.create_subscription(msg_type("fleet_state"), "fleet_state", self._on_state,
                                             subscriber_qos("fleet_state"), raw=True)
        self._sent: set[int] = set()

    def _on_state(self, data: bytes):
        try:
            b = read_batch(data, "fleet_state")
            if not 0 <= b.day < len(self.demand) or b.values.shape[0] != self.demand.shape[1]:
                raise Rejected("length", f"fleet_state day {b.day} of {b.values.shape[0]} slots is not a day of this "
                                         f"company ({len(self.demand)} days, {self.demand.shape[1]} series)")
        except Rejected as e:
            return self._diag.reject("fleet_state", e)
        if b.day in self._sent:
            return
        self._sent.add(b.day)
        self._pub.publish(pack_batch(b.version, b.day, DEMAND_CHANNELS, self.demand[b.day][:, None]))
        self._diag.count("msgs_fleet_demand")


def main(args=None):
    run_node("fleet_feed", FleetFeedNode, args, start_errors=(ValueError, KeyError, OSError))


if __name__ == "__main__":
    main()
