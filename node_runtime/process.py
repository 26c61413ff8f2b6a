"""A node's process: the Jazzy main idiom (`run_node`), the spin loop, stop signals and the stop watchdog.

SIGINT, SIGTERM and SIGHUP only set a flag that the spin loop checks between waits, so the node is destroyed
and shut down in order; a watchdog armed by the first signal ends the process after STOP_GRACE_S, with a
non-zero code, should that order hang. A stop signal while the node is still being imported or built (torch can
take many seconds to load) is taken when the build is done (the process then exits with 0 without spinning; a
second signal meanwhile ends it at once with 128 + the signal): no KeyboardInterrupt traceback, because a node
module run as a program installs these handlers before its heavy imports (`install_stop_signals`). Once the node
is destroyed and shut down, stop signals are ignored (`ignore_stop_signals`): a repeated Ctrl-C during the exit
leaves the clean stop's code.

A launcher that starts nodes as its children (`cogol up`, the launch file) puts its pid in PARENT_ENV: the
node then stops when that process is gone (killed with -9 included), by the kernel's parent-death signal
(Linux `prctl(PR_SET_PDEATHSIG)`) and, where that is not available, by the spin loop seeing `os.getppid()`
change.

Exit codes: 0 a clean stop (whatever asked for it), 1 a node that ran but failed at its job (`EXIT_FAILED`:
the recorder could not write its whole bag), 2 a start error (one FATAL line says why), 128 + signal a stop
the watchdog had to force.
"""
from __future__ import annotations

import os
import sys

_STOP = {"requested": False, "signum": None, "reason": None, "spinning": False, "armed": False, "at": 0.0}
_PARENT = {"pid": None}

STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP")
"""Signals that ask a node to stop cleanly (Ctrl-C, a supervisor's stop, a closed terminal)."""
STOP_GRACE_S = 15.0
"""Seconds a node may take to finish after a stop signal (its last flush, DDS teardown) before the
process exits anyway, with every thread's stack on stderr: a supervisor's SIGTERM must end the node
even if a middleware teardown hangs."""
PARENT_ENV = "COGOL_STOP_WITH_PARENT"
"""Environment variable a launcher sets to its own pid for the nodes it starts: they stop when it is gone."""
EXIT_START_ERROR = 2
"""Exit code of a node that could not start (bad parameters, a missing file): its FATAL line says why."""
EXIT_FAILED = 1
"""Exit code of a node that ran and stopped cleanly but failed at its job (its ERROR line says what)."""
PR_SET_PDEATHSIG = 1


def forced_exit_code(signum: int) -> int:
    """The exit code of a stop the watchdog forced: 128 + the signal, as if the signal had killed the
    process (the shell's convention), so a supervisor tells it from a clean stop (0) or a start error (2)."""
    return 128 + int(signum)


def stop_requested() -> bool:
    """Whether a stop signal came (or the launcher that started this process is gone)."""
    return _STOP["requested"]


def _force_exit(signum: int) -> None:
    import faulthandler
    import sys

    sys.stderr.write(f"[ERROR] node did not finish within {STOP_GRACE_S:g} s of signal {signum}: exiting now "
                     f"with code {forced_exit_code(signum)}; its threads were at:\n")
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    sys.stderr.flush()
    os._exit(forced_exit_code(signum))


def request_stop(signum: int, reason: str | None = None) -> None:
    """Ask the spin loop to return (what the stop signals do); once the node spins, the first request arms the
    watchdog (before, the build runs to its end: a stop can only be taken between Python's own steps)."""
    if not _STOP["requested"]:
        _STOP.update(requested=True, signum=signum, reason=reason or ("parent" if parent_gone() else "signal"))
    if _STOP["spinning"]:
        _arm_watchdog(_STOP["signum"])


def _arm_watchdog(signum: int) -> None:
    import faulthandler
    import sys
    import threading

    if _STOP["armed"]:
        return
    _STOP["armed"] = True
    leave_realtime()  # first: the watchdogs below inherit the main thread's scheduler
    watchdog = threading.Timer(STOP_GRACE_S, _force_exit, args=(signum,))
    watchdog.daemon = True  # never keeps a finished process alive
    watchdog.start()
    # a backstop in C for a hang that holds the GIL (the timer above is Python and would wait for it):
    # 2.5 s later, every thread's stack and exit code 1, still before a launcher's kill (cogol_bringup.stack.STOP_WAIT_S,
    # 20 s), so the stacks of such a hang reach the log
    faulthandler.dump_traceback_later(STOP_GRACE_S + 2.5, exit=True, file=sys.stderr)


def _on_stop_signal(signum, frame) -> None:
    # Never raise from here: the handler runs wherever the main thread is, also inside a C++ extension calling
    # back into Python (torch's import), where an exception aborts the process (std::terminate; soak run 47).
    import time

    if not _STOP["spinning"] and _STOP["requested"]:  # a second signal while it still starts: leave now, unless
        if time.monotonic() - _STOP["at"] > 1.0:     # it is the first one twice (Ctrl-C reaches the whole group,
            os._exit(forced_exit_code(signum))       # and the launcher forwards it too)
        return
    _STOP["at"] = time.monotonic()
    request_stop(signum)


def ignore_stop_signals() -> None:
    """Ignore further stop signals: for a process whose node is destroyed and whose context is shut down, so that
    all that is left is to exit. Why: Python's finalisation puts the default action back on every signal it
    handled (SIGINT then kills the process, -2), and a Fast DDS teardown in the exit takes tens of ms, so a
    second Ctrl-C 50-150 ms after the first (a user pressing twice, or the terminal's and the launcher's copy)
    turned a clean stop into a death by signal. An ignored signal stays ignored through finalisation; the
    watchdog armed by the first signal still ends an exit that hangs."""
    import signal

    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), signal.SIG_IGN)


def install_stop_signals() -> None:
    """SIGINT, SIGTERM and SIGHUP set the stop flag (and arm the watchdog) instead of raising anywhere;
    SIGUSR1 prints every thread's Python stack, from C, so it works while the main thread is stuck inside
    rclpy or DDS (how a test or a user finds out where a node that will not stop is waiting). Idempotent.
    Only for a node's own process: a module calls it when run as a program, before its slow imports."""
    import faulthandler
    import signal
    import sys

    faulthandler.register(signal.SIGUSR1, file=sys.stderr, all_threads=True)
    for name in STOP_SIGNALS:
        signal.signal(getattr(signal, name), _on_stop_signal)


def _set_parent_death_signal(signum: int) -> bool:
    """Linux: have the kernel send `signum` to this process when its parent dies; False where unavailable."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def parent_gone() -> bool:
    """Whether the launcher named by PARENT_ENV is no longer this process's parent (it exited or was
    killed: the process was re-parented)."""
    return _PARENT["pid"] is not None and os.getppid() != _PARENT["pid"]


def watch_parent() -> int | None:
    """With PARENT_ENV set (by a launcher, to its pid): stop when that parent is gone. Returns the watched
    pid, or None when the variable is unset (a node started by hand outlives its shell, as with nohup).

    The parent-death signal (SIGTERM) stops the node the moment the launcher dies; the spin loop's
    `parent_gone` check covers a platform without prctl and a launcher that died before this call."""
    import signal

    text = os.environ.get(PARENT_ENV, "").strip()
    if not text:
        return None
    if not text.isdigit():
        raise ValueError(f"{PARENT_ENV}={text!r}: expected the pid of the launcher")
    _PARENT["pid"] = int(text)
    _set_parent_death_signal(signal.SIGTERM)
    if parent_gone():  # it died before the death signal was armed
        request_stop(signal.SIGTERM, reason="parent")
    return _PARENT["pid"]


RT_PRIORITY_ENV = "COGOL_RT_PRIORITY"
"""What the launchers set (`StackConfig.rt_priority`) for the control loop's nodes: the SCHED_FIFO priority the
node process takes before `rclpy.init`, so that the middleware's threads, created there, inherit it."""


def leave_realtime() -> None:
    """Every thread of the process back on the default scheduler (a stop's work is not time-critical). A SCHED_FIFO
    thread is never preempted by one of equal priority, so a thread spinning at the stop could starve the stop
    watchdogs, which would inherit its priority, until the launcher's SIGKILL (exit 137 at the stop in a soak with
    --rt-priority, where neither watchdog fired)."""
    if not _RT["priority"]:
        return
    _RT["priority"] = 0
    try:
        for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except ProcessLookupError:
                pass
    except OSError:  # going down in priority needs no privilege; nothing else to do if it still fails
        pass


_RT = {"priority": 0}
"""The SCHED_FIFO priority `realtime_scheduling` took (0: none)."""


def realtime_scheduling(logger=None) -> int:
    """Take SCHED_FIFO at the priority `COGOL_RT_PRIORITY` asks (1-99; unset or 0: the default scheduler), as a
    ros2_control loop thread does: the loop's processes then preempt every ordinary and idle-priority task on
    the machine, the first source of late actions on a shared one (docs/benchmarks.md, real-time soak). Where
    the process may not (no CAP_SYS_NICE, an RLIMIT_RTPRIO below it) one warning, and the node runs on the
    default scheduler. Returns the priority in force (0: none)."""
    text = os.environ.get(RT_PRIORITY_ENV, "").strip()
    if not text or text == "0":
        return 0
    try:
        prio = int(text)
        if not 1 <= prio <= 99:
            raise ValueError
    except ValueError:
        _warn(logger, f"{RT_PRIORITY_ENV}={text!r} is no SCHED_FIFO priority 1-99: the default scheduler")
        return 0
    try:  # every thread there is (the imports' own, numpy's BLAS pool); the middleware's, started later, inherit it
        for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
            except ProcessLookupError:  # a thread that ended meanwhile
                pass
    except (PermissionError, OSError) as e:
        _warn(logger, f"cannot take SCHED_FIFO priority {prio} ({e.strerror or e}; it needs CAP_SYS_NICE or an "
                      f"rtprio limit of {prio}): running on the default scheduler")
        return 0
    _RT["priority"] = prio
    return prio


DISCOVERY_PROFILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fastdds_profile.xml")
"""The stack's Fast DDS profile: the defaults but 20 initial participant announcements (Fast DDS: 5)."""
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def fast_discovery() -> None:
    """Point Fast DDS at the stack's profile (`DISCOVERY_PROFILE`) unless a profile file is set already: with Fast
    DDS's 5 initial announcements the sim was often matched with a reader created before it (a launcher's, a
    monitor's) only at the next periodic announcement, 3 s later, which made the first action come at about 4 s
    instead of 1-2 s (docs/benchmarks.md, "Issue 33, items 2-4"). Call before `rclpy.init`."""
    if not any(os.environ.get(k) for k in PROFILE_ENVS) and os.path.isfile(DISCOVERY_PROFILE):
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = DISCOVERY_PROFILE


LOCK_MEMORY_ENV = "COGOL_LOCK_MEMORY"
"""What the launchers set ("1", `StackConfig.realtime`) for the control loop's nodes: lock the process's memory."""
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4


def lock_memory(logger=None) -> bool:
    """With `COGOL_LOCK_MEMORY=1`: lock the process's pages in RAM, those mapped now and later, each once it is
    touched (mlockall MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT), as real-time ROS 2 loops do: a page of the loop is
    then never paged out and faulted back in the middle of a step. ONFAULT faults nothing in ahead, so the resident
    memory stays what the process uses (without it every mapped library and thread stack would be made resident:
    hundreds of MB). Where the process may not (no CAP_IPC_LOCK and a low RLIMIT_MEMLOCK, or a kernel without
    ONFAULT) one warning, and the node runs unlocked. Returns whether the memory is locked."""
    if os.environ.get(LOCK_MEMORY_ENV, "").strip() not in ("1", "true"):
        return False
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        err = ctypes.get_errno()
        _warn(logger, f"cannot lock the memory ({os.strerror(err)}; it needs CAP_IPC_LOCK or `ulimit -l unlimited`): "
                      "running unlocked")
        return False
    return True


def _warn(logger, text: str) -> None:
    if logger is not None:
        logger.warning(text)
    else:
        print(f"[WARN] {text}", file=sys.stderr)


def init_node_process(args=None) -> None:
    """`rclpy.init` for a node's own process, with the stop signals asking `spin_node` to return.

    rclpy's own handlers shut the context down from inside the signal, which races the executor building
    its wait set (RCLError "the given context is not valid") and leaves a traceback instead of a clean exit;
    raising from the handler can land inside rclpy's C++ calls (or inside a bag write). The handler only
    records the request and arms the watchdog. Unparsable `--ros-args` are a ValueError saying so."""
    import rclpy
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions

    install_stop_signals()
    watch_parent()
    from rclpy.logging import get_logger

    realtime_scheduling(get_logger("node_runtime"))
    lock_memory(get_logger("node_runtime"))
    fast_discovery()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except rclpy_implementation.RCLError as e:  # e.g. -p env_kwargs:={"a": 1} without the YAML quotes
        raise ValueError(f"the command line's ROS arguments: {str(e).split(', at ')[0]}") from None


def default_executor():
    """The executor class the nodes spin on: rclpy's EventsExecutor (its C++ event queue wakes once per
    event instead of rebuilding the wait set in Python on every wake: the lockstep loop measured 2.7 ms
    against 3.7 ms per step, and 3.2 against 5.0 ms of CPU per step over the three nodes, docs/benchmarks.md).
    The nodes' callbacks take one argument, as it needs. `COGOL_EXECUTOR=single` selects rclpy's
    SingleThreadedExecutor instead (to compare)."""
    if os.environ.get("COGOL_EXECUTOR", "events") == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    return EventsExecutor


def _nodes(node) -> list:
    return list(node) if isinstance(node, (list, tuple)) else [node]


DRAIN_QUIET_S = 0.25
"""After a stop, a draining node spins on until its progress count has stood still this long..."""
DRAIN_MAX_S = 2.0
"""...or this long has passed (well inside the watchdog's `STOP_GRACE_S`)."""


def drain(ex, progress, quiet: float = DRAIN_QUIET_S, bound: float = DRAIN_MAX_S) -> None:
    """Take what DDS already delivered before a stop: spin `ex` until `progress()` (a count of messages handled)
    has not moved for `quiet` s, or `bound` s in all. Why: a recorder stopped right after its publishers' last
    message (the launcher heard it first) would otherwise close its bag without it."""
    import time

    start = moved = time.monotonic()
    last = progress()
    while (now := time.monotonic()) - start < bound and now - moved < quiet:
        ex.spin_once(timeout_sec=0.02)
        if (count := progress()) != last:
            last, moved = count, time.monotonic()


def spin_node(node, until=None, poll: float = 0.1, executor=None, progress=None) -> bool:
    """Spin `node` (or a list of nodes of one process, on one executor) until `until` (a Future) is done or
    a stop was requested (a signal, or the launcher gone); returns True when the future completed.
    `executor(context=...)` builds the executor (default `default_executor()`). A wait returns as soon as
    work is ready, so `poll` only bounds how long a signal waits to be seen. With `progress` (a count of the
    messages the node handled), a stop first drains what was already delivered (`drain`)."""
    import signal

    nodes = _nodes(node)
    ex = (executor or default_executor())(context=nodes[0].context)
    for n in nodes:
        ex.add_node(n)
    _STOP["spinning"] = True  # from now on a stop closes the node in order, under the watchdog
    if _STOP["requested"]:  # it came while the node was built: the teardown starts now
        _arm_watchdog(_STOP["signum"])
    try:
        while not _STOP["requested"] and (until is None or not until.done()):
            ex.spin_once(timeout_sec=poll)
            if _PARENT["pid"] is not None and parent_gone():
                request_stop(signal.SIGTERM, reason="parent")
        if _STOP["requested"] and progress is not None:
            drain(ex, progress)
        return until is not None and until.done()
    finally:
        for n in nodes:
            ex.remove_node(n)
        ex.shutdown()


def run_node(name: str, make_node, args=None, start_errors: tuple[type[Exception], ...] = (ValueError,),
             finished=None, on_finished=None, executor=None, exit_code=None, progress=None) -> None:
    """The Jazzy main idiom, once for every node process.

    Init with stop-flag signals; build the node (a `start_errors` exception, or unparsable ROS arguments,
    is one FATAL line and exit code 2, not a traceback; a stop that came during the imports or the build
    ends the process with 0 before spinning); freeze the start-up heap so full collections in the loop skip
    it (else 50-100 ms pauses); spin (on `executor`, see `spin_node`) until `finished(node)` (a Future, or
    None: forever) is done or a stop was requested, then `on_finished(node)` if it completed; destroy the
    node and shut down in every case (a node that must close something, a bag, does it in `destroy_node`);
    exit with `exit_code(node)` (default 0). `progress(node)`, a count of messages handled, makes a stop drain
    what DDS already delivered first (a recorder). `make_node` may return a list of nodes: they share the
    process and its executor.
    """
    import gc

    import rclpy
    from rclpy.executors import ExternalShutdownException

    logger = rclpy.logging.get_logger(name)
    try:
        init_node_process(args)
    except ValueError as e:
        logger.fatal(f"cannot start: {e}")
        raise SystemExit(EXIT_START_ERROR) from None
    node, code = None, 0
    try:
        if not _STOP["requested"]:  # a stop while importing: nothing is built, nothing to close
            node = make_node()
            gc.freeze()
            count = (lambda: progress(node)) if progress is not None else None
            if spin_node(node, finished(node) if finished else None, executor=executor,
                         progress=count) and on_finished is not None:
                on_finished(node)
            if _STOP["reason"] == "parent":
                logger.warning(f"the process that started this node (pid {_PARENT['pid']}) is gone: stopping")
    except start_errors as e:
        if node is not None:  # an error of the run, not of the start: its traceback says where
            raise
        logger.fatal(f"cannot start: {e}")
        code = EXIT_START_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in _nodes(node) if node is not None else []:
            n.destroy_node()
        rclpy.try_shutdown()
        ignore_stop_signals()  # the stop is done: a repeated Ctrl-C must not kill the exit (see there)
    if node is not None and exit_code is not None:  # after destroy: closing (a bag) can fail too
        code = int(exit_code(node))
    if code:
        raise SystemExit(code)
