"""`cogol`: the one command-line entry point. The library's subcommands (train, eval, situations, export, backtest,
report) are here; packages above the library add theirs through the `cogol.commands` entry points, as ros2cli's
extensions do (`cogol_bringup.commands`: up, demo; `lab.commands`: reproduce, stats), so the library imports
neither."""
from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import entry_points
from pathlib import Path

COMMANDS = "cogol.commands"
"""The entry-point group of subcommands: each entry is a function that adds its subparser(s) to `cogol`'s."""


def parse_kv(items: list[str] | None) -> dict:
    """`--env-arg num_skus=3` -> {"num_skus": 3} (values parsed as JSON where possible)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--env-arg {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def env_args(a: argparse.Namespace) -> tuple[str | None, dict]:
    """`--env` and `--env-arg`s as (env, env_kwargs), the old spelling `--env inventory --env-arg model=lost_sales`
    read as `--env lost_sales` (`cogol_ros.envs.resolve_env`)."""
    from cogol_ros.envs import resolve_env

    return resolve_env(a.env, parse_kv(a.env_arg))


SAC_ONLY = ("env_arg", "offline_situations", "steps", "device", "num_envs", "learning_starts", "hidden", "batch_size",
            "gamma", "kl_weight", "decoder", "reconstruction_steps", "checkpoint_every", "vae_pretrain_steps",
            "vae_updates_per_episode", "no_tensorboard")
"""`cogol train` options of the SAC family's trainer, which a hindsight learner does not read."""


def torch_threads(n: int | None) -> None:
    """`--threads`: torch's intra-op threads for the run (None: torch's default)."""
    if n is None:
        return
    if n < 1:
        raise ValueError(f"--threads must be >= 1, got {n}")
    import torch

    torch.set_num_threads(n)


def run_dirs(a: argparse.Namespace, seeds: list[int]) -> list[Path]:
    """The run folders of `cogol train`: --seed alone, one seed in OUT; --seeds, one folder OUT/s<seed> each."""
    return [Path(a.out) / f"s{s}" for s in seeds] if a.seeds is not None else [Path(a.out)]


def cmd_train(a: argparse.Namespace) -> int:
    from cogol_ros.learners import LEARNERS

    if a.algo in LEARNERS:
        return train_hindsight_learner(a, LEARNERS[a.algo])
    if a.settings:
        raise ValueError(f"--set configures a hindsight learner ({', '.join(LEARNERS)}); {a.algo} takes its own "
                         "options (cogol train --help)")
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, parse_seeds, train, vae_settings

    try:
        hidden = tuple(int(h) for h in a.hidden.split(","))
    except ValueError:
        raise ValueError(f"--hidden {a.hidden!r}: expected layer widths like 256,256") from None
    more = {} if a.reconstruction_steps is None else {"reconstruction_steps": a.reconstruction_steps}
    a.env = a.env or TrainConfig().env
    a.env, env_kwargs = env_args(a)
    vae = vae_settings(a.env, env_kwargs, a.kl_weight, a.decoder, **more)
    if vae:
        from cogol_ros.learn.agent_input import algorithm

        if not algorithm(a.algo).uses_vae:
            raise ValueError(f"--kl-weight/--decoder/--reconstruction-steps configure the context VAE, which {a.algo} "
                             "does not have")
    cfg = TrainConfig(env=a.env, algo=a.algo, total_steps=a.steps, seed=a.seed, num_envs=a.num_envs,
                      offline_situations=a.offline_situations, env_kwargs=env_kwargs,
                      learning_starts=min(a.learning_starts, a.steps), checkpoint_every_episodes=a.checkpoint_every,
                      vae_pretrain_steps=a.vae_pretrain_steps, vae_updates_per_episode=a.vae_updates_per_episode,
                      sac=SACConfig(hidden=hidden, batch_size=a.batch_size, gamma=a.gamma), vae=vae)
    torch_threads(a.threads)
    seeds = parse_seeds(a.seeds) if a.seeds is not None else [a.seed]
    dirs = run_dirs(a, seeds)
    paths = train(cfg, dirs, seeds, resume=a.resume, progress=not a.quiet, tensorboard=not a.no_tensorboard,
                  device=a.device)
    for s, path in zip(seeds, paths):
        print(f"policy checkpoint{'' if a.seeds is None else f' (seed {s})'}: {path}")
    return 0


def train_hindsight_learner(a: argparse.Namespace, learner) -> int:
    """`cogol train --algo <hindsight learner>`: its config from --set (and --seed), one run folder a seed."""
    from cogol_ros.learn.trainer import parse_seeds
    from cogol_ros.learners import parse_setting

    defaults = a.parser_defaults
    given = [name for name in SAC_ONLY if getattr(a, name) != defaults[name]]
    if given:
        raise ValueError(f"--{given[0].replace('_', '-')} is an option of the SAC family's trainer; {learner.name} "
                         f"takes --set NAME=VALUE for its config")
    if a.env is not None and a.env != learner.env:
        raise ValueError(f"--env {a.env}: {learner.name} learns on env {learner.env}")
    settings = dict(parse_setting(s) for s in a.settings)
    torch_threads(a.threads)
    seeds = parse_seeds(a.seeds) if a.seeds is not None else [settings.pop("seed", a.seed)]
    if a.seeds is not None and "seed" in settings:
        raise ValueError("--set seed=... and --seeds: give the seeds once")
    configs = [learner.config({**settings, "seed": s}) for s in seeds]  # every config checked before any run
    for s, cfg, out in zip(seeds, configs, run_dirs(a, seeds)):
        path = learner.train(cfg, out, progress=not a.quiet)
        print(f"policy file{'' if a.seeds is None else f' (seed {s})'}: {path}")
    return 0


def cmd_eval(a: argparse.Namespace) -> int:
    from cogol_ros.envs import adapter, resolve_asked_env
    from cogol_ros.envs.adapters import load
    from cogol_ros.learn.evaluate import evaluate_policy, format_table, z_rows_for
    from cogol_ros.learners import load as load_agent

    policy = load_agent(a.checkpoint)
    env = resolve_asked_env(a.env or policy.meta["env"], policy.meta["env"])  # `--env inventory` of before too
    env_kwargs = policy.meta.get("env_kwargs", {}) if env == policy.meta["env"] else {}
    z_rows = z_rows_for(env, a.z, env_kwargs)
    table = adapter(env, **env_kwargs).evaluation  # the env's own table (inventory: warehouse KPIs), else per-z returns
    if table:
        result, text = load(table)(policy, z_rows, a.episodes, a.seed, env_kwargs)
    else:
        result = evaluate_policy(policy, env, z_rows, episodes=a.episodes, seed=a.seed, env_kwargs=env_kwargs)
        text = format_table(result)
    print(text)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {a.json}")
    return 0


def cmd_situations_generate(a: argparse.Namespace) -> int:
    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import z_rows_for

    a.env, env_kwargs = env_args(a)
    if Path(a.out).suffix not in (".npz", ".csv"):
        raise ValueError(f"--out {a.out}: expected a .npz or .csv file")
    z = z_rows_for(a.env, a.z, env_kwargs)
    length = a.length or get_spec(a.env, **env_kwargs).episode_length
    d = data.generate(a.env, z, a.num_per_z, length, seed=a.seed, **env_kwargs)
    data.save(d, a.out)
    print(f"wrote {d.sequences.shape[0]} sequences x {d.sequences.shape[1]} steps to {a.out}")
    return 0


def cmd_situations_from_bag(a: argparse.Namespace) -> int:
    from cogol_ros.deploy.bag import situations_from_bag

    env, env_kwargs = env_args(a)
    d = situations_from_bag(a.bag, topic=a.topic, env=env, env_kwargs=env_kwargs, out=a.out,
                            complete_only=a.complete_only)
    print(f"wrote {d.num_sequences} sequences x {d.length} steps of {', '.join(d.channel_names)} to {a.out}")
    return 0


def cmd_situations_from_history(a: argparse.Namespace) -> int:
    from cogol_ros import data
    from cogol_ros.data.history import HistoryConfig, from_history

    a.env, env_kwargs = env_args(a)
    if a.warehouse_column is not None:  # a company: every (warehouse, SKU) series its own sequences
        from cogol_ros.data.company import cmd_from_history

        return cmd_from_history(a, env_kwargs)

    if Path(a.out).suffix.lower() not in (".npz", ".csv"):
        raise ValueError(f"--out {a.out}: expected a .npz or .csv file")
    cfg = HistoryConfig(date_column=a.date_column, sku_column=a.sku_column, quantity_column=a.quantity_column,
                        skus=tuple(a.sku) if a.sku else None, fill=a.fill, outlier_factor=a.outlier_factor,
                        allow_outliers=a.allow_outliers, length=a.length, stride=a.stride,
                        stockout_column=a.stockout_column, onhand_column=a.onhand_column, cycle=a.cycle)
    h = from_history(a.file, env=a.env, env_kwargs=env_kwargs, config=cfg)
    for warning in h.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    data.save(h.data, a.out)
    d = h.data
    mapping = ", ".join(f"{sku} -> demand_{j}" for j, sku in enumerate(h.skus))
    kwargs = " ".join(f"--env-arg {k}={json.dumps(v)}" for k, v in h.env_kwargs.items())
    print(f"{a.file}: {mapping}; {h.days} shared days {h.first_day}..{h.last_day}")
    if h.filled:
        print(f"  filled ({a.fill}): " + ", ".join(f"{sku} {n} days" for sku, n in h.filled.items()))
    if h.outliers_kept:
        print(f"  kept {h.outliers_kept} quantities above {a.outlier_factor:g} x the SKU's median (--allow-outliers)")
    if h.censored is not None:
        print("  stock-out days (censored sales): " + ", ".join(f"{sku} {n}" for sku, n in h.stockout_days.items()))
    tail = h.days - ((h.window_starts[-1] - h.first_day).days + d.length)
    print(f"wrote {d.num_sequences} sequences x {d.length} days (windows from {h.window_starts[0]} to "
          f"{h.window_starts[-1]}, every {(cfg.stride or d.length)} days; the last {tail} day(s) are in none) of "
          f"{d.env} ({kwargs}) to {a.out}")
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from cogol_ros.deploy.onnx_export import export

    result = export(a.checkpoint, a.out)
    for kind, path in result.paths.items():
        print(f"{kind}: {path}")
    for path in result.removed:
        print(f"removed {path} (an encoder of another checkpoint: this one has no belief)")
    print("max |onnxruntime - torch| on probe inputs: "
          + ", ".join(f"{k} {v:.2g}" for k, v in result.max_abs_diff.items()))
    print(f"run it: cogol up {a.out} (or -p agent:={a.out} on the belief and policy nodes)")
    return 0


def cmd_report(a: argparse.Namespace) -> int:
    from cogol_ros.deploy.report import write_report
    from cogol_ros.envs import adapter

    r = write_report(a.bag, a.out, plot_episodes=a.plot_episodes, series=a.series)
    if r["env"] == "fleet":
        from cogol_ros.deploy.report_sections import print_fleet

        print_fleet(r)
        print(f"wrote {Path(a.out) / 'report.json'} and {r['figure']}")
        return 0
    kpis = adapter(r["env"], **r["env_kwargs"]).kpis  # the figures the env's report section adds per episode (inventory: KPIs)
    absent = [t + (" (an agent without a belief, as Situational RL, publishes none)" if t == "belief" else "")
              for t in r["missing"]]
    print(f"{r['bag']}: {r['env']}, {len(r['episodes'])} episodes"
          + (f"; topics not in the bag: {', '.join(absent)}" if absent else ""))
    for e in r["episodes"]:
        ret = "n/a" if e["return"] is None else f"{e['return']:.3f}"
        lat = e["latency_ms"]
        line = (f"  {e['tag'] or '<untagged>'}: {e['steps']} steps, return {ret}, safe actions "
                f"{e['safe_actions'] if e['safe_actions_by'] is None else e['safe_actions_by']}, latency "
                + ("n/a" if lat["p50"] is None else f"p50 {lat['p50']:.2f} ms p99 {lat['p99']:.2f} ms"))
        k = e.get("kpis")
        if k and kpis:
            line += "; " + ", ".join(f"{kpi.label} {k[kpi.name]:{kpi.fmt}}" for kpi in kpis)
        print(line)
    for n in r["notes"]:
        print(f"  note: {n}")
    print(f"wrote {Path(a.out) / 'report.json'} and {r['figure']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from cogol_ros.envs import ENVS
    from cogol_ros.learn.agent_input import ALGORITHMS
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig
    from cogol_ros.learn.vae import DECODERS
    from cogol_ros.learners import LEARNERS

    envs = sorted(ENVS)
    p = argparse.ArgumentParser(prog="cogol", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train COGOL or a baseline, writing a self-describing checkpoint")
    d, dsac = TrainConfig(), SACConfig()  # the one source of every default
    t.add_argument("--env", default=None, choices=envs,
                   help=f"the env to train on (default {d.env}; a hindsight learner's is its own)")
    t.add_argument("--algo", default=d.algo, choices=list(ALGORITHMS) + list(LEARNERS),
                   help="; ".join([f"{a.name}: {a.summary}" for a in ALGORITHMS.values()]
                                  + [f"{l.name} (env {l.env}, --set its config): {l.summary}" for l in LEARNERS.values()]))
    t.add_argument("--offline-situations", default=d.offline_situations,
                   help=".npz or .csv of test-environment situation sequences")
    t.add_argument("--steps", type=int, default=d.total_steps, help="environment steps (the budget)")
    t.add_argument("--seed", type=int, default=d.seed)
    t.add_argument("--seeds", default=None, metavar="0-4",
                   help="train these seeds (a range or a list) as one model with a seed axis, one run folder "
                        "OUT/s<seed> each (each equal to its solo run up to float rounding)")
    t.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"],
                   help="where SAC's networks, optimiser and minibatches live (auto: cuda if available)")
    t.add_argument("--threads", type=int, default=None,
                   help="torch intra-op threads (default torch's); on a shared machine use 1, or run with "
                        "OMP_WAIT_POLICY=PASSIVE in the environment (docs/benchmarks.md)")
    t.add_argument("--num-envs", type=int, default=d.num_envs)
    t.add_argument("--learning-starts", type=int, default=d.learning_starts)
    t.add_argument("--env-arg", action="append", metavar="NAME=VALUE", help="environment keyword argument")
    t.add_argument("--hidden", default=",".join(map(str, dsac.hidden)), help="SAC hidden layer widths")
    t.add_argument("--batch-size", type=int, default=dsac.batch_size, help="SAC minibatch")
    t.add_argument("--gamma", type=float, default=dsac.gamma, help="SAC's discount")
    t.add_argument("--kl-weight", type=float, default=None, 
                   help="the context VAE's KL weight (default: VAEConfig.kl_weight, the paper's)")
    t.add_argument("--decoder", default=None, choices=list(DECODERS),
                   help="the context VAE's decoder (default gaussian; mixture for jump processes)")
    t.add_argument("--reconstruction-steps", type=int, default=None,
                   help="transitions per sequence whose NLL the VAE's loss averages (default 1, the paper's; more "
                        "when the belief pays off only on rare steps: docs/results/cheetah.md section 3)")
    t.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every_episodes,
                   help="episode rounds between checkpoints")
    t.add_argument("--vae-pretrain-steps", type=int, default=d.vae_pretrain_steps,
                   help="VAE updates on the offline sequences before training")
    t.add_argument("--vae-updates-per-episode", type=int, default=d.vae_updates_per_episode)
    t.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", dest="settings",
                   help="a hindsight learner's config field (JSON value: --set episodes=2000 --set "
                        "'family={\"stationary_probability\": 0.5}'); its runs always resume")
    t.add_argument("--out", required=True)
    t.add_argument("--resume", action="store_true",
                   help="continue from the run folders' resume.safetensors if present (a killed run ends as it would have)")
    t.add_argument("--quiet", action="store_true")
    t.add_argument("--no-tensorboard", action="store_true")
    t.set_defaults(func=cmd_train)
    t.set_defaults(parser_defaults={a.dest: a.default for a in t._actions})

    e = sub.add_parser("eval", help="per-z returns of a checkpoint or rule file (inventory: warehouse KPIs)")
    e.add_argument("checkpoint", help="a policy .safetensors, or an inventory rule .json (cogol_ros.inventory.rules)")
    e.add_argument("--env", default=None, choices=envs, help="default: the checkpoint's env")
    e.add_argument("--z", default=None, help="z-set name (test, train, ...) or rows '1.5;3.0'")
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--json", default=None, help="write the results here")
    e.set_defaults(func=cmd_eval)

    s = sub.add_parser("situations", help="offline situation data")
    ssub = s.add_subparsers(dest="situations_command", required=True)
    g = ssub.add_parser("generate", help="sample situation sequences of an env for given z (no agent)")
    g.add_argument("--env", default="tracking", choices=envs)
    g.add_argument("--z", default="test")
    g.add_argument("--num-per-z", type=int, default=16)
    g.add_argument("--length", type=int, default=None)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--env-arg", action="append", metavar="NAME=VALUE")
    g.add_argument("--out", required=True, help=".npz or .csv")
    g.set_defaults(func=cmd_situations_generate)

    fb = ssub.add_parser("from-bag", help="turn a recorded situation topic into offline situation data")
    fb.add_argument("bag")
    fb.add_argument("--topic", default="situation")
    fb.add_argument("--env", default=None, choices=envs, help="check the channels against this env's spec")
    fb.add_argument("--env-arg", action="append", metavar="NAME=VALUE")
    fb.add_argument("--complete-only", action="store_true", help="drop episodes the recording cut off")
    fb.add_argument("--out", required=True, help=".npz or .csv")
    fb.set_defaults(func=cmd_situations_from_bag)

    from cogol_ros.data.history import FILLS, HistoryConfig

    hc = HistoryConfig()
    fh = ssub.add_parser("from-history", help="turn a warehouse's demand export (date, sku, quantity rows) into "
                                              "offline situation data")
    fh.add_argument("file", help="CSV, one row per (date, SKU), ISO dates")
    fh.add_argument("--env", default="inventory", choices=envs)
    fh.add_argument("--env-arg", action="append", metavar="NAME=VALUE",
                    help="environment keyword argument; num_skus, if given, must be the number of SKUs taken")
    fh.add_argument("--sku", action="append", default=None, metavar="NAME",
                    help="a SKU to take, repeated; SKU j is demand_j (default: all SKUs, sorted)")
    fh.add_argument("--date-column", default=hc.date_column)
    fh.add_argument("--sku-column", default=hc.sku_column)
    fh.add_argument("--warehouse-column", default=None, metavar="NAME",
                    help="a company's history: every (warehouse, SKU) series its own one-SKU sequences (windows from "
                         "its own first day), named in OUT.series.json (docs/fleet.md)")
    fh.add_argument("--quantity-column", default=hc.quantity_column)
    fh.add_argument("--stockout-column", default=hc.stockout_column,
                    help="a column flagging the days that sold out (1/0, true/false, yes/no): their sales are censored")
    fh.add_argument("--onhand-column", default=hc.onhand_column,
                    help="a column of the units left at the end of the day (0: sold out, its sales censored)")
    fh.add_argument("--cycle", type=int, default=hc.cycle,
                    help="the demand cycle of an env with cycle channels (lost_sales; 7: the weekday)")
    fh.add_argument("--fill", default=hc.fill, choices=FILLS,
                    help="a day without a row for a SKU: an error, zero demand, or the day before's")
    fh.add_argument("--length", type=int, default=hc.length, help="days per sequence (default: the episode length)")
    fh.add_argument("--stride", type=int, default=hc.stride, help="days between window starts (default: the length)")
    fh.add_argument("--outlier-factor", type=float, default=hc.outlier_factor,
                    help="refuse quantities above this many times the SKU's median daily quantity")
    fh.add_argument("--allow-outliers", action="store_true", help="keep quantities above the outlier bound")
    fh.add_argument("--out", required=True, help=".npz or .csv")
    fh.set_defaults(func=cmd_situations_from_history)

    from cogol_ros.data.company import add_generate_parser

    add_generate_parser(ssub)

    x = sub.add_parser("export", help="a policy checkpoint as ONNX graphs (encoder step, actor) for onnxruntime")
    x.add_argument("checkpoint", help="a policy .safetensors")
    x.add_argument("--out", required=True, help="folder for actor.onnx and encoder_step.onnx (created)")
    x.set_defaults(func=cmd_export)

    from cogol_ros.inventory.backtest import add_adapt_parser
    from cogol_ros.inventory.backtest import add_parser as add_backtest

    add_backtest(sub)
    add_adapt_parser(sub)

    from cogol_ros.deploy.report import PLOT_EPISODES

    rp = sub.add_parser("report", help="a recorded run's returns, safe actions, latencies (inventory: stock, orders, "
                                       "demand, KPIs; tracking: angles, belief) from its bag: JSON + PNG")
    rp.add_argument("bag", help="a rosbag2 folder recorded by the stack (cogol up --record, the recorder node)")
    rp.add_argument("--out", required=True, help="folder for report.json and report.png")
    rp.add_argument("--plot-episodes", type=int, default=PLOT_EPISODES, help="episodes drawn in detail in the figure")
    rp.add_argument("--series", default=None, metavar="WH/SKU",
                    help="a fleet bag (cogol up --fleet): this series day by day, beside the aggregate page")
    rp.set_defaults(func=cmd_report)

    for command in sorted(entry_points(group=COMMANDS), key=lambda ep: ep.name):
        command.load()(sub)  # up, demo (cogol_bringup.commands), reproduce, stats (lab.commands)
    return p


def command_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser for `cogol ARGV...`: an entry point's command (`cogol up`, ...) gets a parser of its own alone,
    which needs none of the library's training configs (their defaults import torch): the launcher of a deploy-only
    install, without torch, runs `cogol up EXPORT` (and stays small); any other command gets `build_parser()`."""
    for command in entry_points(group=COMMANDS):
        if argv[:1] == [command.name]:
            p = argparse.ArgumentParser(prog="cogol", description=__doc__)
            command.load()(p.add_subparsers(dest="command", required=True))
            return p
    return build_parser()


def main(argv: list[str] | None = None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else list(argv)
        args = command_parser(argv).parse_args(argv)  # build_parser: seconds, its configs import torch
        return args.func(args)
    except (ValueError, FileNotFoundError) as e:
        print(f"cogol: error: {e}", file=sys.stderr)
        return 2
    except BaseException as e:  # Ctrl-C outside a stack (which handles it itself): quiet, the shell's code
        if not interrupted(e):
            raise
        print("cogol: interrupted", file=sys.stderr)
        return 130


def interrupted(e: BaseException) -> bool:
    """Whether `e` is a Ctrl-C or was raised by one. An extension module whose initialisation is interrupted
    (rclpy's pybind11 core, while `up` imports it) re-raises the KeyboardInterrupt as an ImportError from it."""
    seen: set[int] = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


if __name__ == "__main__":
    sys.exit(main())
