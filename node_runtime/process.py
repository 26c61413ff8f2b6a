"""A node's process: the Jazzy main idiom (`run_node`), the spin loop and the stop watchdog.

SIGINT and SIGTERM only set a flag that the spin loop checks between waits, so the node is destroyed and
shut down in order; a watchdog armed by the first signal ends the process after STOP_GRACE_S, with a
non-zero code, should that order hang.
"""
from __future__ import annotations

_STOP = {"requested": False}
STOP_GRACE_S = 15.0
"""Seconds a node may take to finish after a stop signal (its last flush, DDS teardown) before the
process exits anyway, with every thread's stack on stderr: a supervisor's SIGTERM must end the node
even if a middleware teardown hangs (seen once in CI, not reproduced here)."""


def forced_exit_code(signum: int) -> int:
    """The exit code of a stop the watchdog forced: 128 + the signal, as if the signal had killed the
    process (the shell's convention), so a supervisor tells it from a clean stop (0) or a start error (2)."""
    return 128 + int(signum)


def _force_exit(signum: int) -> None:
    import faulthandler
    import os
    import sys

    sys.stderr.write(f"[ERROR] node did not finish within {STOP_GRACE_S:g} s of signal {signum}: exiting now "
                     f"with code {forced_exit_code(signum)}; its threads were at:\n")
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stderr.flush()
    os._exit(forced_exit_code(signum))


def init_node_process(args=None) -> None:
    """`rclpy.init` for a node's own process, with SIGINT and SIGTERM asking `spin_node` to return.

    rclpy's own handlers shut the context down from inside the signal, which races the executor building
    its wait set (RCLError "the given context is not valid") and leaves a traceback instead of a clean exit;
    raising from the handler can land inside rclpy's C++ calls (or inside a bag write). The handler only
    records the request and arms the watchdog. SIGUSR1 dumps every thread's stack to stderr.
    """
    import faulthandler
    import signal
    import sys
    import threading

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # SIGUSR1 prints every thread's Python stack, from C, so it works while the main thread is stuck inside
    # rclpy or DDS (how a test or a user finds out where a node that will not stop is waiting)
    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)

    def _request_stop(signum, frame):
        if not _STOP["requested"]:
            _STOP["requested"] = True
            watchdog = threading.Timer(STOP_GRACE_S, _force_exit, args=(signum,))
            watchdog.daemon = True  # never keeps a finished process alive
            watchdog.start()
            # a backstop in C for a hang that holds the GIL (the timer above is Python and would wait for it):
            # 5 s later, every thread's stack and exit code 1
            faulthandler.dump_traceback_later(STOP_GRACE_S + 5.0, exit=True, file=sys.stderr)

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)


def default_executor():
    """The executor class the nodes spin on: rclpy's EventsExecutor (its C++ event queue wakes once per
    event instead of rebuilding the wait set in Python on every wake: the lockstep loop measured 2.7 ms
    against 3.7 ms per step, and 3.2 against 5.0 ms of CPU per step over the three nodes, docs/benchmarks.md).
    The nodes' callbacks take one argument, as it needs. `COGOL_EXECUTOR=single` selects rclpy's
    SingleThreadedExecutor instead (to compare)."""
    import os

    if os.environ.get("COGOL_EXECUTOR", "events") == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    return EventsExecutor


def _nodes(node) -> list:
    return list(node) if isinstance(node, (list, tuple)) else [node]


def spin_node(node, until=None, poll: float = 0.1, executor=None) -> bool:
    """Spin `node` (or a list of nodes of one process, on one executor) until `until` (a Future) is done or
    a stop signal came; returns True when the future completed. `executor(context=...)` builds the executor
    (default `default_executor()`). A wait returns as soon as work is ready, so `poll` only bounds how long
    a signal waits to be seen."""
    nodes = _nodes(node)
    ex = (executor or default_executor())(context=nodes[0].context)
    for n in nodes:
        ex.add_node(n)
    try:
        while not _STOP["requested"] and (until is None or not until.done()):
            ex.spin_once(timeout_sec=poll)
        return until is not None and until.done()
    finally:
        for n in nodes:
            ex.remove_node(n)
        ex.shutdown()


def run_node(name: str, make_node, args=None, start_errors: tuple[type[Exception], ...] = (ValueError,),
             finished=None, on_finished=None, executor=None) -> None:
    """The Jazzy main idiom, once for every node process.

    Init with stop-flag signals; build the node (a `start_errors` exception is a fatal log and exit code 2,
    not a traceback); freeze the start-up heap so full collections in the loop skip it (else 50-100 ms
    pauses); spin (on `executor`, see `spin_node`) until `finished(node)` (a Future, or None: forever) is
    done or a stop signal came, then `on_finished(node)` if it completed; destroy the node and shut down
    in every case (a node that must close something, a bag, does it in `destroy_node`). `make_node` may
    return a list of nodes: they share the process and its executor.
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
        if spin_node(node, finished(node) if finished else None, executor=executor) and on_finished is not None:
            on_finished(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in _nodes(node) if node is not None else []:
            n.destroy_node()
        rclpy.try_shutdown()
