"""The experiments `cogol reproduce NAME` runs: each one's protocol class (its named protocols in `VERSIONS`, the
one its field defaults are `BASE`, the default and the one docs/results.md's summary quotes `HEADLINE`) and its `run_<name>`; `reproduce` runs one
into `lab.reproduce.results`' layout."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

from lab.reproduce import console
from lab.reproduce.belief import BeliefExperiment, run_belief
from lab.reproduce.cheetah import CheetahExperiment, run_cheetah
from lab.reproduce.deploy import DeployExperiment, run_deploy
from lab.reproduce.inventory import InventoryExperiment, rule_set, run_inventory
from lab.reproduce.lost_sales import LostSalesExperiment, run_lost_sales
from lab.reproduce.lost_sales_learned import LostSalesLearnedExperiment, run_lost_sales_learned
from lab.reproduce.lost_sales_offline import LostSalesOfflineExperiment, run_lost_sales_offline
from lab.reproduce.results import result_dir, variant
from lab.reproduce.theory import TheoryExperiment, run_theory
from lab.reproduce.tracking import TrackingExperiment, run_tracking


@dataclass(frozen=True)
class Experiment:
    protocol: type
    """The dataclass of its protocols (`VERSIONS`, `BASE`, `HEADLINE`, a `version` field)."""
    run: Callable[..., dict[str, Any]]
    """run(out_dir, protocol, **shared): writes <name>.json (+ .png) into out_dir and returns the result."""
    shared: Callable[[Path, Any], dict[str, Path]] = field(default=lambda root, exp: {})
    """Folders under DIR/<name>/ that protocols share (their keyword arguments of `run`)."""
    lines: Callable[[dict[str, Any]], list[str]] = console.algorithm_table
    """What `cogol reproduce` prints of its result (`lab.reproduce.console`)."""


EXPERIMENTS: dict[str, Experiment] = {
    "tracking": Experiment(TrackingExperiment, run_tracking),
    "belief": Experiment(BeliefExperiment, run_belief, lines=console.belief),
    "cheetah": Experiment(CheetahExperiment, run_cheetah),
    "inventory": Experiment(InventoryExperiment, run_inventory,
                            lambda root, exp: {"rules_dir": root / "rules" / rule_set(asdict(exp))},
                            lines=console.inventory),
    "deploy": Experiment(DeployExperiment, run_deploy, lines=console.deploy),
    "theory": Experiment(TheoryExperiment, run_theory, lines=console.theory),
    "lost-sales": Experiment(LostSalesExperiment, run_lost_sales, lines=console.lost_sales),
    "lost-sales-learned": Experiment(LostSalesLearnedExperiment, run_lost_sales_learned,
                                     lines=console.lost_sales_learned),
    "lost-sales-offline": Experiment(LostSalesOfflineExperiment, run_lost_sales_offline,
                                     lines=console.lost_sales_offline),
}


def protocol(name: str, version: str | None = None, **given):
    """Experiment `name`'s protocol `version` (None: its HEADLINE) with the fields `given` on top (a command's
    --seeds, --steps ...; `env_kwargs` add to the protocol's own), and the fields that changed what the protocol
    fixes. ValueError for an unknown experiment, protocol or field."""
    from lab.reproduce.runs import versioned

    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}")
    cls = EXPERIMENTS[name].protocol
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(given) - known)
    if unknown:
        raise ValueError(f"{name}: its protocol has no {', '.join(unknown)} (fields: {', '.join(sorted(known))})")
    base = versioned(cls, version)
    if "env_kwargs" in given:
        given = {**given, "env_kwargs": {**cls.VERSIONS[base.version].get("env_kwargs", {}), **given["env_kwargs"]}}
    changed = {k: v for k, v in given.items() if k != "env_kwargs" and _plain(getattr(base, k)) != _plain(v)}
    extra = {k: v for k, v in given.get("env_kwargs", {}).items() if base.env_kwargs.get(k) != v}
    if extra:
        changed["env_kwargs"] = extra
    return versioned(cls, version, **given), changed


def _plain(value: Any) -> Any:
    return list(map(_plain, value)) if isinstance(value, (list, tuple)) else value


def plan(name: str, root: str | Path, version: str | None = None, **given) -> tuple[Any, Path]:
    """(protocol, folder) of `reproduce` with these arguments, without running it: the folder is
    root/<name>/<protocol>/, or `results.variant` where `given` changes what the protocol fixes."""
    exp, changed = protocol(name, version, **given)
    return exp, result_dir(root, name, variant(exp.version, changed))


def reproduce(name: str, root: str | Path, version: str | None = None, **given) -> tuple[dict[str, Any], Path]:
    """Run experiment `name` under protocol `version` (its fields `given` on top) into the folder of `plan`;
    returns (result, the folder)."""
    exp, out = plan(name, root, version, **given)
    entry = EXPERIMENTS[name]
    return entry.run(out, exp, **entry.shared(Path(root) / name, exp)), out
