"""The contract in rclpy terms: QoS profiles and message classes of each topic, diagnostics, stamps.

Every node takes its QoS and message types from here (read from contract.yaml), so a profile changed
in the contract changes in every node at once, and the tests check the running graph against the same file.
"""
from __future__ import annotations

import importlib
import time
from collections import deque
from functools import lru_cache

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from cogol_ros.contract import load_contract

_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE, "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


@lru_cache(maxsize=None)
def _contract() -> dict:
    return load_contract()


def qos(topic: str) -> QoSProfile:
    """The QoS profile the contract gives `topic` (e.g. "state", "episode", "/diagnostics")."""
    c = _contract()
    p = c["qos"][c["topics"][topic]["qos"]]
    return QoSProfile(reliability=_RELIABILITY[p["reliability"]], durability=_DURABILITY[p["durability"]],
                      history=HistoryPolicy.KEEP_LAST, depth=int(p["depth"]))


def msg_type(topic: str):
    """The message class of `topic`, imported from its `pkg/msg/Name` string."""
    pkg, _, name = _contract()["topics"][topic]["type"].split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def stamp_ns(header) -> int:
    """A header's stamp as integer nanoseconds (exact pairing key)."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class RateLimitedLog:
    """Log a rejection at most once per `period` seconds per reason, counting what was suppressed."""

    def __init__(self, logger, period: float = 2.0):
        self.logger, self.period = logger, period
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, reason: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(reason, -1e9) >= self.period:
            extra = self._suppressed.pop(reason, 0)
            self.logger.warning(text + (f" ({extra} more like this suppressed)" if extra else ""))
            self._last[reason] = now
        else:
            self._suppressed[reason] = self._suppressed.get(reason, 0) + 1


class LatencyWindow:
    """The last N latencies (seconds), summarised as p50/p99 in milliseconds."""

    def __init__(self, size: int = 1000):
        self.samples: deque[float] = deque(maxlen=size)

    def add(self, seconds: float) -> None:
        self.samples.append(seconds)

    def summary(self) -> dict[str, float]:
        if not self.samples:
            return {}
        a = np.asarray(self.samples) * 1e3
        return {"latency_p50_ms": float(np.percentile(a, 50)), "latency_p99_ms": float(np.percentile(a, 99))}


class Diagnostics:
    """Counters and values of one node, published as a DiagnosticArray on /diagnostics at 1 Hz."""

    def __init__(self, node, name: str, period: float = 1.0):
        from diagnostic_msgs.msg import DiagnosticArray

        self.node, self.name = node, name
        self.counters: dict[str, int] = {}
        self.values: dict[str, float | str] = {}
        self.latency = LatencyWindow()
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", qos("/diagnostics"))
        self._t0 = time.monotonic()
        self._timer = node.create_timer(period, self.publish)

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def wait_for_all_acked(self, timeout: float) -> bool:
        """Block until every subscriber has the last status (reliable QoS): a node's final status is
        not lost when its process exits right after publishing it."""
        from rclpy.duration import Duration

        return self._pub.wait_for_all_acked(Duration(seconds=timeout))

    def publish(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        elapsed = max(time.monotonic() - self._t0, 1e-9)
        kv = {**{k: str(v) for k, v in self.counters.items()},
              **{f"{k}_rate_hz": f"{v / elapsed:.2f}" for k, v in self.counters.items() if k.startswith("msgs_")},
              **{k: (f"{v:.4f}" if isinstance(v, float) else str(v)) for k, v in self.values.items()},
              **{k: f"{v:.3f}" for k, v in self.latency.summary().items()}}
        problems = sum(v for k, v in self.counters.items() if k.startswith(("rejected", "timeouts", "safe_actions")))
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
                                  name=f"{self.node.get_fully_qualified_name()}: {self.name}",
                                  message=f"{problems} rejected/timeouts/safe actions" if problems else "ok",
                                  hardware_id=self.name, values=[KeyValue(key=k, value=v) for k, v in sorted(kv.items())])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)


_STOP = {"requested": False}
STOP_GRACE_S = 15.0
"""Seconds a node may take to finish after a stop signal (its last flush, DDS teardown) before the
process exits anyway, with every thread's stack on stderr: a supervisor's SIGTERM must end the node
even if a middleware teardown hangs (seen once in CI, not reproduced here)."""


def _force_exit(signum: int) -> None:
    import faulthandler
    import os
    import sys

    sys.stderr.write(f"[ERROR] node did not finish within {STOP_GRACE_S:g} s of signal {signum}: exiting now; "
                     "its threads were at:\n")
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stderr.flush()
    os._exit(0)


def init_node_process(args=None) -> None:
    """`rclpy.init` for a node's own process, with SIGINT and SIGTERM asking `spin_node` to return.

    rclpy's own handlers shut the context down from inside the signal, which races the executor building
    its wait set (RCLError "the given context is not valid") and leaves a traceback instead of a clean exit;
    raising from the handler can land inside rclpy's C++ calls. The handler only records the request: the
    spin loop checks it between waits, so the node is destroyed and shut down in order; and it arms a
    watchdog that ends the process after STOP_GRACE_S should that order hang.
    """
    import signal
    import threading

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    def _request_stop(signum, frame):
        if not _STOP["requested"]:
            _STOP["requested"] = True
            watchdog = threading.Timer(STOP_GRACE_S, _force_exit, args=(signum,))
            watchdog.daemon = True  # never keeps a finished process alive
            watchdog.start()

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)


def spin_node(node, until=None, poll: float = 0.1) -> bool:
    """Spin `node` on a SingleThreadedExecutor until `until` (a Future) is done or a stop signal came;
    returns True when the future completed. A wait returns as soon as work is ready, so `poll` only
    bounds how long a signal waits to be seen."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not _STOP["requested"] and (until is None or not until.done()):
            executor.spin_once(timeout_sec=poll)
        return until is not None and until.done()
    finally:
        executor.remove_node(node)
        executor.shutdown()


def run_node(name: str, make_node, args=None, start_errors: tuple[type[Exception], ...] = (ValueError,),
             finished=None, on_finished=None) -> None:
    """The Jazzy main idiom, once for every node process.

    Init with stop-flag signals; build the node (a `start_errors` exception is a fatal log and exit code 2,
    not a traceback); freeze the start-up heap so full collections in the loop skip it (else 50-100 ms
    pauses); spin until `finished(node)` (a Future, or None: forever) is done or a stop signal came, then
    `on_finished(node)` if it completed; destroy the node and shut down in every case.
    """
    import gc

    import rclpy
    from rclpy.executors import ExternalShutdownException

    init_node_process(args)
    node = None
    try:
        try:
            node = make_node()
        except start_errors as e:
            rclpy.logging.get_logger(name).fatal(f"cannot start: {e}")
            raise SystemExit(2) from None
        gc.freeze()
        if spin_node(node, finished(node) if finished else None) and on_finished is not None:
            on_finished(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
