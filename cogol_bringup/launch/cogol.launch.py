"""The cogol-ros node stack for full ROS 2 installs: `ros2 launch cogol_bringup cogol.launch.py agent:=FILE`.

The processes and their parameters are `cogol_bringup.stack.processes`, the one description `cogol up` starts
too; the launch arguments are StackConfig's fields (`launch_arguments`, e.g. `z:=[3.0] episodes:=2
record:=out/bag feed:=process namespace:=/cogol`), read by `cogol_bringup.stack.launch_config` (agent:=
takes a policy checkpoint, its export or an inventory rule file, as `cogol up` does; `checkpoint:=` is its deprecated
alias, read with a warning; `backend:=numpy` runs an export's belief and policy nodes on numpy alone, as `cogol up
--backend numpy`). What a node's exit does is
`launch_exit`, a pure function of the exit event, the one `cogol up` follows (`stack.on_process_exit`): the
sim's exit shuts the launch down, with the sim's exit code (0 after its episodes); another node failing shuts it
down with that node's code; `ros2 launch` then exits with that code. The nodes get the launch process's pid
(`stack.PARENT_ENV`), so they stop if it is killed. Where the launch package is not installed this file still
imports (its pure parts are tested); `generate_launch_description` then says what to use instead.
"""
from __future__ import annotations

from typing import NamedTuple

try:
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
    from launch.event_handlers import OnProcessExit
    from launch.events import Shutdown
    from launch_ros.actions import Node
except ImportError:  # the launch package is part of a full ROS install, not of the PyPI wheels
    LaunchDescription = None


def launch_arguments() -> list[tuple[str, str, str]]:
    """(name, default as text or None for a required one, description) of each launch argument: the fields
    of StackConfig ("" for env and env_kwargs means the agent's), then the deprecated aliases (`LAUNCH_ALIASES`);
    the argument an alias stands for defaults to "" (one of the two is required: `launch_config` says so)."""
    import dataclasses

    from cogol_bringup.stack import LAUNCH_ALIASES, LAUNCH_ONLY, StackConfig
    from node_runtime.params import field_docs

    docs, out = field_docs(StackConfig), []
    for f in dataclasses.fields(StackConfig):
        if f.name in LAUNCH_ONLY:
            continue
        if f.name in LAUNCH_ALIASES.values():
            default = ""  # required, but given by its alias too
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            default = None  # required
        elif f.name == "env" or f.default is None or f.default_factory is not dataclasses.MISSING:
            default = ""  # none, or the agent's
        else:
            default = str(f.default)
        out.append((f.name, default, docs.get(f.name, "")))
    out += [(old, "", f"Deprecated alias of {new}: give {new}:=FILE.") for old, new in LAUNCH_ALIASES.items()]
    return out


class LaunchExit(NamedTuple):
    """What the launch does when a node exits."""

    shutdown: bool
    """Emit Shutdown (stop every node)."""
    reason: str
    """The Shutdown's reason, or what is logged."""
    exit_code: int | None
    """The exit code `ros2 launch` must give (None: leave it; 0 is the launch's own)."""


def launch_exit(name: str, returncode: int, shutting_down: bool) -> LaunchExit:
    """The launch's answer to node `name` exiting with `returncode` (the OnProcessExit event's): the stack's rule
    (`cogol_bringup.stack.on_process_exit`) while the launch runs; nothing once it is shutting down anyway
    (a Ctrl-C, or after the sim's exit: the other nodes' exits are the stop itself)."""
    from cogol_bringup.stack import on_process_exit

    if shutting_down:
        return LaunchExit(False, f"{name} exited while the launch shuts down", None)
    d = on_process_exit(name, returncode)
    return LaunchExit(d.stop, d.message, d.code if d.failed else None)


_EXIT = {"code": None}


def _exit_with(code: int) -> None:
    """Make `ros2 launch` exit with `code` (launch itself returns 0 after a Shutdown): the last thing the
    process does, after launch has stopped every node and returned (logs flushed first)."""
    import atexit
    import logging
    import os
    import sys

    def hard_exit():
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
        logging.shutdown()
        os._exit(_EXIT["code"])

    if _EXIT["code"] is None:
        atexit.register(hard_exit)
    _EXIT["code"] = code


def _on_exit(name: str):
    def handle(event, context):
        plan = launch_exit(name, event.returncode, context.is_shutdown)
        if plan.exit_code is not None:
            _exit_with(plan.exit_code)
        if not plan.shutdown:
            return [LogInfo(msg=plan.reason)] if not context.is_shutdown else []
        return [LogInfo(msg=plan.reason), EmitEvent(event=Shutdown(reason=plan.reason))]
    return handle


def _nodes(context):
    import os

    from cogol_bringup.stack import PARENT_ENV, launch_config, processes

    warnings = []
    cfg = launch_config({name: context.launch_configurations.get(name) for name, _, _ in launch_arguments()},
                        warn=warnings.append)
    # no `name`: it would rename every node of a process (the agent runs two); each executable names its own
    out = [LogInfo(msg=w) for w in warnings]
    for p in processes(cfg):
        node = Node(package=p.package, executable=p.executable, namespace=cfg.namespace, parameters=[p.parameters],
                    output="screen", additional_env={PARENT_ENV: str(os.getpid()), **p.env})
        out += [node, RegisterEventHandler(OnProcessExit(target_action=node, on_exit=_on_exit(p.name)))]
    return out


def generate_launch_description():
    if LaunchDescription is None:
        raise RuntimeError("the ROS 2 launch package is not installed: use `cogol up AGENT ...`, which "
                           "starts the same processes (cogol_bringup.stack.processes)")
    args = [DeclareLaunchArgument(name, description=doc) if default is None else
            DeclareLaunchArgument(name, default_value=default, description=doc)
            for name, default, doc in launch_arguments()]
    return LaunchDescription(args + [OpaqueFunction(function=_nodes)])
