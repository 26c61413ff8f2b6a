"""`cogol demo`, the main job: each env's demo scenario (the function its adapter's `demo` names), in the order the
envs are registered, with the options of `DemoConfig`.

* `tracking_demo`: the node stack as separate processes over DDS on Tracking-1D at a target speed outside the
  training range (sim, situation feed, belief, policy with the shipped COGOL checkpoint, recorder), then the
  offline evaluation of that checkpoint and of the Situational RL one at that z, and which seeds they are
  beside the headline protocol's listed claims (`tracking_selection_note`).
* `lost_sales_demo`: one of the lost-sales benchmark's instances (`LOST_SALES_INSTANCE`) as a warehouse, cold
  start, censored sales: the stack with the shipped hindsight policy (the learner of `cogol reproduce
  lost-sales-learned`, under COGOL's belief, trained once over a family of problems), with the online KM-CBS
  rule (the same information) and with capped base-stock tuned with the true demand (more information); profit
  and cost per period, fill rate and stock-out share from `cogol report` of
  each bag, beside the protocol's figures for the instance over its many trajectories.
* `warehouse_demo`: the inventory stack replaying the most recent window of a warehouse's demand export
  (converted as `cogol situations from-history` does), once with the shipped inventory COGOL checkpoint and
  once with the EWMA order-up-to rule as the policy node; profit, fill rate and cycle service level of both
  from `cogol report` of each bag, the live KPIs of `kpi_node`, and the checkpoint's seed and rank beside the
  inventory headline protocol's listed claims (`inventory_selection_note`).

Both run lockstep with `PATIENT_TIMEOUTS`: the demo shows what a policy does, so a late answer on a busy machine
waits instead of turning into a safe action.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from cogol_bringup.stack import PATIENT_TIMEOUTS
from cogol_ros import ASSETS


DEMO_SKU = "ice-cone"
"""The SKU of cogol_ros/assets/warehouse_history.csv the warehouse demo replays (the shipped inventory checkpoint
has one SKU; the first SKU in sorted order, fixed before any run)."""
DEMO_WINDOW = -1
"""Which 100-day window of the converted history the demo replays: the most recent (fixed before any run)."""
LOST_SALES_INSTANCE = "p10-L3-geometric"
"""The lost-sales benchmark instance the demo runs as a warehouse (fixed before any run through the stack: the
highest-variance demand at the middle lead time, where the learned policy's lead over the online rule is largest
in the protocol's tables)."""
LOST_SALES_PERIODS = 200
"""Periods of the demo's cold-start episode: the benchmark's first horizon T."""
FLEET_COMPANY = "generate:3,100,90,7,10,10"
"""The company of the demo's fleet part (`cogol up --fleet`): 3 warehouses x 100 SKUs, 90 days, seed 7, 10 series
joining late and 10 leaving early (`cogol_ros.data.company.generate_company`; fixed before any run)."""


@dataclass(frozen=True)
class DemoConfig:
    """What `cogol demo` runs (its options of the same names)."""

    out: str = "out/demo"
    """Folder of the bags, the converted demand history and the reports."""
    checkpoint: str | None = None
    """Tracking: the policy checkpoint (None: the shipped COGOL one)."""
    z: float = 3.0
    """Tracking: the target speed, rad/s (training z are 0.5, 1, 2, 2.5)."""
    episodes: int = 3
    """Tracking: lockstep episodes."""
    seed: int = 0
    """Episode k resets its env with seed + k (the warehouse's initial stock too)."""
    inventory_checkpoint: str | None = None
    """Warehouse: the policy checkpoint (None: the shipped inventory COGOL one)."""
    inventory_rule: str | None = None
    """Warehouse: the rule file the policy node runs beside it (None: the shipped EWMA order-up-to rule)."""
    inventory_history: str = str(ASSETS / "warehouse_history.csv")
    """Warehouse: a long-format demand export (date, sku, quantity), converted by from-history."""
    inventory_sku: str = DEMO_SKU
    """Warehouse: the SKU of the export to replay (the shipped checkpoint has one SKU)."""
    inventory_episodes: int = 1
    """Warehouse: episodes per agent, each the same window."""
    fleet_company: str = FLEET_COMPANY
    """Fleet: the company the lost-sales part ends with, through one stack (a CSV or generate:W,S,D,...; "" skips)."""


def demos() -> dict[str, Callable[[DemoConfig], None]]:
    """{name: its demo scenario} of every registered env that has one, in registration order (named as on the
    command line, `--skip-NAME`: lost_sales is "lost-sales")."""
    from cogol_ros.envs import ENVS, adapter
    from cogol_ros.envs.adapters import load

    return {name.replace("_", "-"): load(a.demo) for name in ENVS if (a := adapter(name)).demo}


def tracking_demo(a: DemoConfig) -> None:
    """The tracking stack (sim + situation feed + belief + policy + recorder) at an unseen target speed, its bag,
    the offline evaluation of the same checkpoint and of the situational one, and which seeds they are."""
    import time

    from cogol_ros.deploy.bag import bag_topics
    from cogol_ros.learn.evaluate import evaluate_policy
    from cogol_ros.learn.policy import Policy
    from cogol_bringup.stack import StackConfig, up

    checkpoint = a.checkpoint or str(ASSETS / "tracking_cogol.safetensors")
    bag = Path(a.out) / time.strftime("bag_%Y%m%d_%H%M%S")
    z = [float(a.z)]
    print(f"cogol demo: {checkpoint}\n  tracking, target speed z = {z[0]} rad/s (not a training z), {a.episodes} "
          f"lockstep episodes, situation from a feed node, recording {bag}")
    result = up(StackConfig(agent=checkpoint, env="tracking", z=z, seed=a.seed, episodes=a.episodes,
                            feed="process", record=str(bag), namespace="/cogol_demo", **PATIENT_TIMEOUTS))
    returns = np.asarray(result["returns"], dtype=float)
    print(f"node stack: mean return {returns.mean():.2f} over {len(returns)} episodes")
    counts = ", ".join(f"{t.rsplit('/', 1)[-1]} {n}" for t, (_, n) in sorted(bag_topics(bag).items()))
    print(f"bag {bag}: {counts}")
    print(f"offline reference at z = {z[0]} (cogol eval, 10 episodes, internal situation process):")
    for name in ("tracking_cogol", "tracking_situational"):
        path = checkpoint if name == "tracking_cogol" else str(ASSETS / f"{name}.safetensors")
        res = evaluate_policy(Policy.load(path), "tracking", np.asarray([z]), episodes=10, seed=1000)
        lo, hi = res["per_z"][0]["ci95"]
        print(f"  {Policy.load(path).algo:>12}: {res['per_z'][0]['mean']:8.2f}  95% CI [{lo:.2f}, {hi:.2f}]")
    if a.checkpoint is None:
        print(tracking_selection_note(json.loads((ASSETS / "tracking_selection.json").read_text()), z[0]))


def warehouse_demo(a: DemoConfig) -> None:
    """The inventory stack (sim + feed replaying a converted demand history + agent + kpi node + recorder), once
    with the COGOL checkpoint and once with the EWMA rule; reports of both bags and their KPIs side by side."""
    from cogol_ros import data
    from cogol_ros.data.history import HistoryConfig, from_history
    from cogol_ros.inventory.rules import load_rule

    checkpoint = a.inventory_checkpoint or str(ASSETS / "inventory_cogol.safetensors")
    rule = a.inventory_rule or str(ASSETS / "inventory_ewma.json")
    if a.inventory_checkpoint is None and not Path(checkpoint).is_file():
        print(f"\ncogol demo, warehouse: not run: {checkpoint} is not shipped yet (cogol reproduce inventory --protocol "
              "4-residual --out lab/results, then python lab/scripts/ship_checkpoints.py --inventory; or give "
              "--inventory-checkpoint)")
        return
    for path, what in ((checkpoint, "--inventory-checkpoint"), (rule, "--inventory-rule")):
        if not Path(path).is_file():
            raise ValueError(f"{path} is missing: ship it (python lab/scripts/ship_checkpoints.py --inventory) or give "
                             f"{what}")
    from cogol_ros.learn.policy import Policy

    policy = Policy.load(checkpoint)
    env_kwargs = dict(policy.meta.get("env_kwargs", {}))
    if dict(load_rule(rule).env_kwargs) != env_kwargs:
        raise ValueError(f"{rule}: env_kwargs {load_rule(rule).env_kwargs} differ from the checkpoint's {env_kwargs}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    history = Path(a.inventory_history)
    all_skus = from_history(history, env="inventory").skus  # what the converter makes of the whole file
    h = from_history(history, env="inventory", env_kwargs=env_kwargs, config=HistoryConfig(skus=(a.inventory_sku,)))
    situations = out / f"warehouse_history_{a.inventory_sku}.npz"
    data.save(h.data, situations)
    sequence = DEMO_WINDOW % h.data.num_sequences
    start = h.window_starts[sequence]
    print(f"\ncogol demo, warehouse: {history} has SKUs {', '.join(all_skus)} (num_skus={len(all_skus)}); the "
          f"checkpoint has {len(h.skus)} SKU, so {a.inventory_sku} -> demand_0 (cogol situations from-history --sku "
          f"{a.inventory_sku}): {h.data.num_sequences} windows of {h.data.length} days in {situations}; replaying "
          f"window {sequence} (from {start}, the most recent) by a feed node, {a.inventory_episodes} lockstep "
          f"episode(s) each (initial stock drawn by seed {a.seed} + k)")
    rows = _run_and_report({policy.algo: checkpoint, load_rule(rule).name: rule}, out, "inventory",
                           env="inventory", env_kwargs=env_kwargs, seed=a.seed, episodes=a.inventory_episodes,
                           feed=f"file:{situations}", feed_sequence=sequence, namespace="/cogol_demo_inv")
    for name, (rep, _) in rows.items():
        sources = {ep.get("orders_source") for ep in rep["episodes"]}
        if sources != {"action_cmd"}:
            raise RuntimeError(f"{rep['bag']}: the orders placed are not the sim's action_cmd ({sources})")
    _print_kpis(rows, 18, (("profit", "profit", 8, ".2f"), ("fill rate", "fill_rate", 9, ".3f"),
                           ("cycle service", "cycle_service_level", 13, ".3f")), "per episode, from the bag's report")
    for name, (rep, report_dir) in rows.items():
        live = _last_live_kpi(rep["bag"])
        if live:
            print(f"  {name:>18}  live on the kpi topic (kpi_node), day {live['days']:.0f}: profit {live['profit']:.2f}, "
                  f"fill rate {live['fill_rate']:.3f}, cycle service {live['cycle_service_level']:.3f}")
    for name, (rep, report_dir) in rows.items():
        print(f"  report of {name}: {report_dir / 'report.json'} and {rep['figure']}")
    selection = ASSETS / "inventory_selection.json"
    if a.inventory_checkpoint is None and selection.is_file():
        print(inventory_selection_note(json.loads(selection.read_text())))
    else:
        print(f"  note: {checkpoint} is not a shipped checkpoint chosen by the rule of docs/checkpoints.md (given, or "
              f"no {selection.name} yet): one run, no conclusion; docs/results.md has the multi-seed comparison")


def _run_and_report(agents: dict[str, str], out: Path, prefix: str, **stack) -> dict[str, tuple[dict, Path]]:
    """Each agent (name -> its file) through the stack with the same settings `stack` (StackConfig fields),
    recorded to out/bag_<prefix>_<name>_<stamp>; name -> (`cogol report` of its bag, the report's folder)."""
    import time

    from cogol_ros.deploy.report import write_report
    from cogol_bringup.stack import StackConfig, up

    stamp = time.strftime("%Y%m%d_%H%M%S")
    rows = {}
    for name, agent in agents.items():
        bag = out / f"bag_{prefix}_{name}_{stamp}"
        print(f"  {name}: {agent}, recording {bag}")
        up(StackConfig(agent=agent, record=str(bag), **stack, **PATIENT_TIMEOUTS),
           log=lambda line: print(f"    {line}"))
        report_dir = out / f"report_{prefix}_{name}_{stamp}"
        rows[name] = (write_report(bag, report_dir), report_dir)
    return rows


def _print_kpis(rows: dict[str, tuple[dict, Path]], width: int, columns: tuple[tuple[str, str, int, str], ...],
                note: str) -> None:
    """A table of each agent's report KPIs per episode: columns (header, KPI key, width, format)."""
    print(f"  {'':>{width}}  " + "  ".join(f"{h:>{w}}" for h, _, w, _ in columns) + f"   ({note})")
    for name, (rep, _) in rows.items():
        for ep in rep["episodes"]:
            k = ep["kpis"]
            print(f"  {name:>{width}}  " + "  ".join(f"{k[key]:{w}{fmt}}" for _, key, w, fmt in columns)
                  + f"   {ep['tag']}")


def _last_live_kpi(bag) -> dict[str, float]:
    """The last `kpi` message recorded in `bag` (name -> value), {} if none was."""
    from cogol_ros.deploy.bag import bag_topics, iter_messages

    if not any(t.rsplit("/", 1)[-1] == "kpi" for t in bag_topics(bag)):
        return {}
    last = None
    for m in iter_messages(bag, ["kpi"]):
        last = m.msg
    return {} if last is None else dict(zip(last.name, (float(v) for v in last.position)))


def headline_note(headline: dict) -> list[str]:
    """The headline protocol's listed claims, as its result has them (docs/results.md quotes the same)."""
    lines = [f"  the headline protocol {headline['protocol']!r} ({headline['seeds']} seeds, {headline['result']}), its "
             "claims listed before its run (paired 95% interval over seeds, Holm over the list):"]
    for c in headline["claims"]:
        lo, hi = c["ci95"]
        lines.append(f"    {'holds' if c['holds'] else 'not established'}: {c['name']}: {c['mean']:+.1f} [{lo:+.1f}, "
                     f"{hi:+.1f}], Holm p {c['p_holm']:.2g}")
    return lines


def _which(sel: dict) -> str:
    """The protocol a shipped checkpoint comes from: the headline one or an exploratory one, by name."""
    name = sel.get("protocol") or ""
    kind = "headline" if name and name == sel["headline"]["protocol"] else "exploratory"
    return f"the {kind} protocol {name!r} ({sel['result']})" if name else f"the {kind} protocol of {sel['result']}"


def _retrained(s: dict, value: str, fmt: str) -> str:
    """How a retrained checkpoint's scores stand against its protocol row ('' for the protocol's own run)."""
    if "reproduced" not in s:
        return ""
    if s["reproduced"]:
        return "; retrained with the protocol's config, it scores the protocol's row exactly"
    return (f"; retrained alone with the protocol's config (the protocol trained its seeds batched): "
            f"{value.replace('_', ' ')} {s[f'{value}_retrained']:{fmt}}, at most {s['max_abs_difference']:.2g} from the row per "
            f"{'z' if value.endswith('return') else 'pattern'}")


def inventory_selection_note(sel: dict) -> str:
    """Which seed the shipped inventory checkpoint is, and the headline protocol's claims (docs/results.md)."""
    lines = [f"  the shipped inventory checkpoint: {sel['rule']}: seed {sel['seed']}, rank {sel['rank']}, pooled "
             f"test profit {sel['pooled_test_profit']:.2f} in the protocol{_retrained(sel, 'pooled_test_profit', '.2f')} "
             f"(one seed and one replayed window are one sample; it comes from {_which(sel)}, action "
             f"{sel['env_kwargs'].get('action', 'order_up_to')})"]
    return "\n".join(lines + headline_note(sel["headline"]))


def tracking_selection_note(sel: dict, z: float) -> str:
    """Which seeds the shipped checkpoints are, and the headline protocol's claims (docs/results.md)."""
    lines = [f"the shipped checkpoints ({sel['rule']}; from {_which(sel)}; one seed is one sample, this demo's "
             f"z = {z:g}):"]
    for algo, s in sel["algos"].items():
        lines.append(f"  {algo:>12}: seed {s['seed']}, rank {s['rank']}, pooled test return {s['pooled_test_return']:.1f} "
                     f"in the protocol{_retrained(s, 'pooled_test_return', '.1f')}")
    return "\n".join(lines + headline_note(sel["headline"]))


def lost_sales_demo(a: DemoConfig) -> None:
    """A lost-sales benchmark instance through the stack (sim with its censored sales, policy node, kpi node,
    recorder), with the shipped hindsight policy, the online KM-CBS rule and CBS tuned with the true demand, on the
    same demand path (the sim's draws depend on the seed only); reports of the bags side by side, and the committed
    figures of the instance."""
    from cogol_ros.inventory.lost_sales_benchmark import instance, stack_env_kwargs, z_row

    policy, online, rule, selection = (ASSETS / n for n in ("lost_sales_hindsight.safetensors", "lost_sales_online.json",
                                                            "lost_sales_cbs.json", "lost_sales_selection.json"))
    for path in (policy, online, rule, selection):
        if not path.is_file():
            raise ValueError(f"{path} is missing: ship it (python lab/scripts/ship_checkpoints.py --lost-sales)")
    sel = json.loads(selection.read_text())
    inst = instance(sel["instance"])
    env_kwargs, z = stack_env_kwargs(inst, int(sel["periods"])), z_row(inst)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"\ncogol demo, lost sales: instance {inst.id} of the Lyu, Zhang & Xin (2024) benchmark ({inst.family} demand "
          f"of mean {inst.mean:g}, lead time {inst.lead_time}, p = {inst.penalty:g}, h = {inst.holding:g}), "
          f"{sel['periods']} periods from a cold start; the agent sees sales and stock-outs only (censored demand)")
    rows = _run_and_report({"hindsight": str(policy), "online-rule": str(online), "cbs-true": str(rule)}, out,
                           "lost_sales", env="lost_sales",
                           env_kwargs=env_kwargs, z=z, seed=a.seed, episodes=1, namespace="/cogol_demo_ls")
    _print_kpis(rows, 12, (("profit/period", "profit_per_period", 13, ".2f"), ("cost/period", "cost_per_period", 11, ".2f"),
                           ("fill rate", "fill_rate", 9, ".3f"), ("no stock-out", "cycle_service_level", 12, ".3f")),
                "from the bag's report")
    for name, (rep, report_dir) in rows.items():
        live = _last_live_kpi(rep["bag"])
        if live:
            print(f"  {name:>12}  live on the kpi topic (kpi_node), period {live['days']:.0f}: profit/period "
                  f"{live['profit'] / max(live['days'], 1.0):.2f}, fill rate {live['fill_rate']:.3f}")
        print(f"  report of {name}: {report_dir / 'report.json'} and {rep['figure']}")
    print(lost_sales_selection_note(sel))
    if a.fleet_company:
        fleet_demo(a)


FLEET_AGENTS = {"learned": "lost_sales_scaled.safetensors", "rule": "lost_sales_estimated.json"}
"""The fleet part's agents: the scale-free learner and the scale-free online rule (the same information)."""


def fleet_demo(a: DemoConfig) -> None:
    """A company's series through one stack (`cogol up AGENT --fleet COMPANY`: the fleet sim and one fleet agent for
    every series), once with the shipped scale-free learner and once with the scale-free online rule; the aggregate
    KPIs of both from `cogol report` of each bag, side by side, per warehouse and in total."""
    import time

    from cogol_ros.deploy.report import write_report
    from cogol_bringup.stack import StackConfig, up

    out = Path(a.out)
    stamp = time.strftime("%Y%m%d_%H%M%S")
    print(f"\ncogol demo, fleet: company {a.fleet_company} through one stack (fleet_sim + ONE fleet_agent serving "
          "every series as one batch a day, each series its own stream; series join and leave without a restart)")
    reports = {}
    for name, file in FLEET_AGENTS.items():
        bag = out / f"bag_fleet_{name}_{stamp}"
        t0 = time.monotonic()
        up(StackConfig(agent=str(ASSETS / file), fleet=a.fleet_company, record=str(bag),
                       namespace="/cogol_demo_fleet", action_timeout=120.0), log=lambda line: None)
        rep = reports[name] = write_report(bag, out / f"report_fleet_{name}_{stamp}")["fleet"]
        print(f"  {name}: {file}, {rep['series']} series x {rep['days']} days in {time.monotonic() - t0:.1f} s "
              f"({rep['joined']} joined, {rep['left']} left); bag {bag}")
    cols = (("profit/day", "profit_per_day", ".1f"), ("fill rate", "fill_rate", ".3f"), ("lost units", "lost_units", ".0f"),
            ("stock (units)", "stock_value", ".0f"))
    print(f"  {'':>14}" + "".join(f"{h:>16}" for h, _, _ in cols) + "   (scored days: after each series' warm-up)")
    first = next(iter(reports.values()))
    for row in ["total", *first["warehouses"]]:
        for name, rep in reports.items():
            k = rep["total"] if row == "total" else rep["warehouses"][row]
            print(f"  {row + ' ' + name:>14}" + "".join(f"{k[key]:>16{fmt}}" for _, key, fmt in cols))
    worst = first["worst"][0] if first["worst"] else None
    if worst:
        print(f"  worst series of the {next(iter(reports))} policy: {worst['id']} ({worst['profit_per_day']:.2f} a day); "
              f"`cogol report BAG --series {worst['id']}` shows it day by day")


def lost_sales_selection_note(sel: dict) -> str:
    """What the protocol measured on the demo's instance (docs/results.md 7.2), beside the one path run here."""
    c = sel["cold_start_profit"]
    return (f"  one demand path is one sample. The protocol ({sel['result']}) on {sel['instance']}, mean profit per period "
            f"over the first {sel['periods']} periods of its cold-start trajectories (common random numbers; standard "
            f"errors): hindsight {c['hindsight']:.2f} ({c['hindsight_se']:.2f}), CBS with the true demand "
            f"{c['cbs_true']:.2f} ({c['cbs_true_se']:.2f}), the online KM-CBS rule {c['online_rule']:.2f} "
            f"({c['online_rule_se']:.2f}), the best published online method {c['published_online']:.1f}. The shipped "
            f"policy is the row's only training run (seed {sel['seed']}).")
