"""`cogol up` and `cogol demo`: the bringup's subcommands, registered with the `cogol` CLI through the
`cogol.commands` entry points (pyproject.toml), as ros2cli's command extensions are, so the library's CLI
imports nothing of the bringup. Their option defaults are `StackConfig`'s and `DemoConfig`'s."""
from __future__ import annotations

import argparse
import dataclasses
import sys

from cogol_ros.cli import parse_kv


def acting_meta(path: str) -> dict:
    """The description (env, env_kwargs, layouts) of what `cogol up` runs, without loading its networks: a rule
    file's or a hindsight policy's, a checkpoint's header, an export's metadata (`backends.read_meta`)."""
    from cogol_ros.inventory.agent_files import is_agent_file, load_agent_file
    from cogol_ros.learn.backends import read_meta

    return load_agent_file(path).meta if is_agent_file(path) else read_meta(path)


def stack_config(a: argparse.Namespace, agent: str):
    """The `StackConfig` of `cogol up`'s options: the agent's env and env_kwargs, the options on top."""
    from cogol_bringup.stack import StackConfig

    meta = acting_meta(agent)  # read, not loaded: the launcher needs no networks (and no torch for an export)
    try:
        z = [float(v) for v in a.z.split(",")] if a.z else []
    except ValueError:
        raise ValueError(f"--z {a.z!r}: expected numbers separated by commas, e.g. --z 3.0") from None
    env_kwargs = {**meta.get("env_kwargs", {}), **parse_kv(a.env_arg)}  # the sim's instance: L, p, h ...
    return StackConfig(agent=agent, env=meta["env"], env_kwargs=env_kwargs, z=z,
                       z_set=a.z_set, seed=a.seed, episodes=a.episodes, mode=a.mode, rate=a.rate, feed=a.feed,
                       record=a.record, namespace=a.namespace, domain_id=a.domain_id,
                       action_timeout=a.action_timeout, input_timeout=a.input_timeout, compose=a.compose,
                       rt_priority=a.rt_priority, realtime=a.realtime, backend=a.backend, fleet=a.fleet,
                       fleet_days=a.fleet_days)


def cmd_up(a: argparse.Namespace) -> int:
    """The stack's exit code: 0, the failing node's (the sim's when it failed), or 128 + a stop signal."""
    from cogol_bringup.stack import StackError, up

    cfg = stack_config(a, a.agent)
    try:
        result, code = up(cfg, ignore_signals_after=True), 0  # after the stop a Ctrl-C has nothing left to stop
    except StackError as e:  # one message, no traceback
        result, code = e.result, e.code
        print(f"cogol up: {e}", file=sys.stderr)
    returns = result["returns"]
    if cfg.fleet is not None and result["episodes"]:  # one run of the company's days: its KPIs, not a mean return
        k = result["episodes"][-1].get("kpi", {})
        print(f"fleet: profit {k.get('profit', float('nan')):.1f}, profit per day {k.get('profit_per_day', float('nan')):.2f}, "
              f"fill rate {k.get('fill_rate', float('nan')):.3f}, lost units {k.get('lost_units', float('nan')):.0f}, "
              f"stock value {k.get('stock_value', float('nan')):.1f} units" + (f"; bag: {result['bag']}" if result["bag"] else ""))
    elif returns:  # none after a start failure or an early stop: no mean of nothing
        print(f"{len(returns)} episodes, mean return {sum(returns) / len(returns):.2f}"
              + (f"; bag: {result['bag']}" if result["bag"] else ""))
    elif result["bag"]:
        print(f"no episode finished; bag: {result['bag']}")
    return code


def stack_args(p: argparse.ArgumentParser) -> None:
    """The options of a stack run, with `StackConfig`'s defaults (its node fields' are the nodes' own)."""
    from cogol_bringup.stack import MODES
    from cogol_ros.learn.backends import BACKENDS
    from cogol_bringup.stack import StackConfig as S  # its defaults are the nodes' (SimConfig, PolicyNodeConfig)

    p.add_argument("--z", default=None, help="z of the sim, comma separated (default: drawn from --z-set)")
    p.add_argument("--env-arg", action="append", metavar="NAME=VALUE",
                   help="an env kwarg of the sim on top of the checkpoint's (e.g. lead_time=3 for a lost-sales instance)")
    p.add_argument("--z-set", default=S.z_set)
    p.add_argument("--seed", type=int, default=S.seed, help="episode k uses env seed SEED + k")
    p.add_argument("--episodes", type=int, default=S.episodes)
    p.add_argument("--mode", default=S.mode, choices=MODES)
    p.add_argument("--rate", type=float, default=S.rate, help="realtime steps per second (0: 1/dt)")
    p.add_argument("--feed", default=S.feed, help="'process' or 'file:PATH': an external situation feed node")
    p.add_argument("--record", default=S.record, help="bag folder to record the loop topics into")
    p.add_argument("--namespace", default=S.namespace, help="ROS namespace of every node (hd means /hd)")
    p.add_argument("--domain-id", type=int, default=S.domain_id, help="ROS_DOMAIN_ID, 0..232")
    p.add_argument("--action-timeout", type=float, default=S.action_timeout,
                   help="seconds the sim waits for an action")
    p.add_argument("--compose", action="store_true",
                   help="belief and policy nodes in one process (policy_node agent): one DDS hop fewer per step")
    p.add_argument("--input-timeout", type=float, default=S.input_timeout,
                   help="seconds the policy node waits for a state's situation and belief")
    p.add_argument("--rt-priority", type=int, default=S.rt_priority, metavar="N",
                   help="SCHED_FIFO priority 1-99 of the loop's nodes (sim, belief, policy), as ros2_control runs "
                        "its loop; needs CAP_SYS_NICE or `ulimit -r N` (else a warning); 0: the default scheduler")
    p.add_argument("--backend", default=S.backend, choices=BACKENDS,
                   help="the belief and policy nodes' runtime: torch (a .safetensors), onnx or numpy (an export, "
                        "`cogol export`; numpy needs neither torch nor onnxruntime), auto: torch for a checkpoint, "
                        "for an export onnx where onnxruntime is installed, else numpy")
    p.add_argument("--fleet", default=S.fleet, metavar="FILE",
                   help="a company's series through one stack: a (date, warehouse, sku, quantity) CSV or "
                        "generate:W,S,D[,SEED[,JOINS[,LEAVES]]]; CHECKPOINT is then the one lost-sales agent file "
                        "every series runs (fleet_sim + fleet_agent); --env-arg lead_time=.. penalty=.. holding_cost=..")
    p.add_argument("--fleet-days", type=int, default=S.fleet_days, help="days of the company to run (0: all)")
    p.add_argument("--realtime", action="store_true",
                   help="the real-time configuration of the loop (on an export): --compose, the export's graphs "
                        "(--backend), SCHED_FIFO 20 (or --rt-priority) and locked memory where permitted; with "
                        "--mode realtime --rate HZ for a loop at HZ")


def add_up(sub) -> None:
    """`cogol up AGENT`: the node stack as processes."""
    u = sub.add_parser("up", help="start the node stack (sim, belief, policy, feed, recorder) as processes")
    stack_args(u)
    u.add_argument("agent", metavar="AGENT", help="the file the stack acts with, by its kind: a policy .safetensors (or "
                                                 "its export), an inventory rule .json or a lost-sales hindsight policy "
                                                 "(the policy node runs those two alone, stepped)")
    u.set_defaults(func=cmd_up)


def _skip_dest(env: str) -> str:
    return "skip_" + env.replace("-", "_")


def cmd_demo(a: argparse.Namespace) -> int:
    """Each env's demo scenario (`cogol_bringup.demo`): tracking at an unseen target speed, the warehouse replaying
    a demand history, the lost-sales benchmark instance as a warehouse."""
    from cogol_bringup.demo import DemoConfig, demos

    cfg = DemoConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(DemoConfig)})
    for name, run in demos().items():
        if not getattr(a, _skip_dest(name)):
            run(cfg)
    return 0


def add_demo(sub) -> None:
    """`cogol demo`: the main job."""
    from cogol_bringup.demo import DemoConfig, demos

    d, dd = sub.add_parser("demo", help="the main job: a short demonstration (each env's demo scenario)"), DemoConfig()
    d.add_argument("--out", default=dd.out)
    d.add_argument("--checkpoint", default=dd.checkpoint, help="default: the shipped tracking COGOL checkpoint")
    d.add_argument("--z", type=float, default=dd.z, help="target speed (rad/s); training z are 0.5, 1, 2, 2.5")
    d.add_argument("--episodes", type=int, default=dd.episodes)
    d.add_argument("--seed", type=int, default=dd.seed)
    for name in demos():
        d.add_argument(f"--skip-{name}", dest=_skip_dest(name), action="store_true", help=f"skip the {name} part")
    d.add_argument("--inventory-checkpoint", default=dd.inventory_checkpoint,
                   help="default: the shipped inventory COGOL checkpoint")
    d.add_argument("--inventory-rule", default=dd.inventory_rule, help="default: the shipped EWMA order-up-to rule file")
    d.add_argument("--inventory-history", default=dd.inventory_history,
                   help="a warehouse's long-format demand export (date, sku, quantity), converted by from-history")
    d.add_argument("--inventory-sku", default=dd.inventory_sku,
                   help="the SKU of the demand export to replay (the checkpoint has one SKU)")
    d.add_argument("--inventory-episodes", type=int, default=dd.inventory_episodes,
                   help="episodes per agent, each the same window")
    d.add_argument("--fleet-company", default=dd.fleet_company,
                   help="the company the lost-sales part runs through one fleet stack (a CSV or generate:W,S,D,...; "
                        "'' skips it)")
    d.set_defaults(func=cmd_demo)
