"""Fair tuning: every algorithm of a protocol, the oracle included, gets the same candidates, the same budget
and the same selection rule, on a held-out pattern of its *own* training set; no test return is seen.

The rule (`TuningRule`, run by `tune`) is a coordinate search in three stages, each starting from the
previous stage's choice: the discount (each of `gammas` at SAC's default entropy target and the protocol's
update ratio), then the entropy target (each of `target_entropies`), then the update ratio (each of
`updates_per_step`). A candidate trains the rule's `seeds` (distinct from the protocol's) for `steps` on the
fit part of the algorithm's training z set and scores the mean return over the held-out part, averaged
over the seeds; the best score wins its stage (a tie keeps the earlier candidate, listed first: the
protocol's default). Every algorithm runs the same number of candidates, of seeds and of steps.

The split of each training z set is a pair of z sets of the env (`TuningRule.splits`): tracking's
algorithms that train on "train" fit "train_inner" {0.5, 1, 2} and hold out "val_extrap" {2.5}; the oracle,
which trains on the test z and is told z, fits "test_inner" {1.5, 3} and holds out "test_val" {3.5}. Each
extrapolates beyond what it fits by one step of its set, as COGOL must at the test z. COGOL's offline
situations while tuning come from the held-out z set (its "test" of the split), as `lab/scripts/tracking_check.py
--holdout` has it.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cogol_ros.config_json import from_json
from lab.reproduce.runs import Protocol, process_pool, train_and_eval_group


@dataclass(frozen=True)
class TuningRule:
    """Candidates, budget and splits of the fair tuning stage (see the module docstring)."""

    gammas: tuple[float, ...] = (0.99, 0.9, 0.7)
    """Stage 1: SAC's discount."""
    target_entropies: tuple[float | None, ...] = (None, -3.0)
    """Stage 2: SAC's entropy target (None: -dim(A), SAC's default)."""
    updates_per_step: tuple[float, ...] = (0.5, 1.0)
    """Stage 3: SAC updates per environment step."""
    seeds: tuple[int, ...] = (100, 101, 102)
    """Tuning seeds, none of them a protocol seed."""
    steps: int = 40_000
    """Environment steps of each candidate run (the protocol's budget)."""
    splits: dict[str, tuple[str, str]] = field(default_factory=lambda: {
        "train": ("train_inner", "val_extrap"), "test": ("test_inner", "test_val")})
    """Per training z set of an algorithm: (the z set a candidate fits, the held-out z set it is scored on)."""

    def __post_init__(self):
        for name in ("gammas", "target_entropies", "updates_per_step", "seeds"):
            if not getattr(self, name):
                raise ValueError(f"TuningRule.{name} must list at least one candidate")
        if len(set(self.seeds)) != len(self.seeds) or self.steps < 1:
            raise ValueError(f"TuningRule: distinct seeds and steps >= 1, got {self.seeds}, {self.steps}")


STAGES = (("gamma", "gammas"), ("target_entropy", "target_entropies"), ("updates_per_step", "updates_per_step"))
"""(setting, the rule's candidate field), in the order the search runs them."""


def _overrides(setting: dict[str, Any]) -> dict[str, Any]:
    """TrainConfig overrides of a setting {gamma, target_entropy, updates_per_step}."""
    sac = {"gamma": float(setting["gamma"])}
    if setting["target_entropy"] is not None:
        sac["target_entropy"] = float(setting["target_entropy"])
    return {"sac": sac, "updates_per_step": float(setting["updates_per_step"])}


def candidate_name(setting: dict[str, Any]) -> str:
    te = "default" if setting["target_entropy"] is None else f"{setting['target_entropy']:g}"
    return f"gamma={setting['gamma']:g}_entropy={te}_ups={setting['updates_per_step']:g}"


def _job(algo: str, setting: dict[str, Any], rule: TuningRule, exp: dict[str, Any], out: Path):
    """The `train_and_eval_group` job of one candidate: the protocol's runs with the split and the setting."""
    from cogol_ros.learn.agent_input import algorithm

    fit, held_out = rule.splits[algorithm(algo).z_set]
    over = dict(exp.get("train_overrides") or {})
    extra = _overrides(setting)
    over["sac"] = {**over.get("sac", {}), **extra["sac"]}
    over.update({"updates_per_step": extra["updates_per_step"], "z_set": fit})
    if algorithm(algo).offline_data:
        over["offline_z_set"] = held_out
    # no offline file while tuning: COGOL's offline situations are the held-out z set's, generated
    job_exp = {**exp, "steps": rule.steps, "gamma": None, "eval_sets": (held_out,), "train_overrides": over,
               "per_algo": {}, "tuning": None, "cogol_offline": None, "scores_only": True}
    # under runs/, as a protocol's own trained runs are (kept beside the result, not committed); their scores are
    # committed beside it (runs.result_path), and they are all the tuning needs: a fresh clone re-trains none
    return (algo, tuple(rule.seeds), job_exp, str(out / algo / candidate_name(setting) / "runs"))


def _score(runs: list[dict[str, Any]]) -> float:
    return float(np.mean([np.mean(list(r["per_z"].values())) for r in runs]))


def tune(exp, out_dir: str | Path, rule: TuningRule | None = None) -> dict[str, Any]:
    """Run the rule for every algorithm of protocol `exp` (a `runs.Protocol`) under out_dir/<algo>/<candidate>/runs/
    (finished candidate runs are reused) and write out_dir/tuning.json; returns {"rule", "chosen": {algo:
    setting}, "overrides": {algo: TrainConfig overrides}, "stages": {algo: [{candidate: score}]}}."""
    rule = rule or TuningRule()
    out = Path(out_dir)
    base = asdict(exp)
    default_ups = float((base.get("train_overrides") or {}).get("updates_per_step", 0.5))
    chosen = {a: {"gamma": rule.gammas[0], "target_entropy": None, "updates_per_step": default_ups}
              for a in exp.algos}
    stages: dict[str, list[dict[str, float]]] = {a: [] for a in exp.algos}
    for setting_name, field_name in STAGES:
        values = getattr(rule, field_name)
        cands = [(a, {**chosen[a], setting_name: v}) for a in exp.algos for v in values]
        jobs = [_job(a, s, rule, base, out) for a, s in cands]
        if exp.workers > 1 and len(jobs) > 1:
            with process_pool(exp.workers) as pool:
                results = list(pool.map(train_and_eval_group, jobs))
        else:
            results = [train_and_eval_group(j) for j in jobs]
        for a in exp.algos:
            scores = {candidate_name(s): (_score(r), s) for (b, s), r in zip(cands, results) if b == a}
            stages[a].append({name: sc for name, (sc, _) in scores.items()})
            best = max(scores.values(), key=lambda x: x[0])  # max keeps the first of equal scores
            chosen[a] = best[1]
    result = {"rule": asdict(rule), "chosen": chosen, "overrides": {a: _overrides(s) for a, s in chosen.items()},
              "stages": stages}
    out.mkdir(parents=True, exist_ok=True)
    (out / "tuning.json").write_text(json.dumps(result, separators=(",", ":")))
    return result


def candidate_scores(out_dir: str | Path) -> dict[str, dict[str, float]]:
    """{algo: {candidate: score}} of every finished candidate under out_dir/<algo>/<candidate>/run_results/ (the
    committed results, read as `tune` scores them): a tuning stage's standing before its tuning.json exists."""
    out: dict[str, dict[str, float]] = {}
    for folder in sorted(Path(out_dir).glob("*/*/run_results")):
        runs = [json.loads(f.read_text())["result"] for f in sorted(folder.glob("*.json"))]
        if runs:
            out.setdefault(folder.parent.parent.name, {})[folder.parent.name] = _score(runs)
    return out


def main(argv=None) -> int:
    """Print the finished candidates' scores of a tuning folder, one line each."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m lab.reproduce.tuning", description=main.__doc__)
    ap.add_argument("folder", help="a protocol's tuning/ folder, e.g. lab/results/cheetah/confirmatory/tuning")
    for algo, cands in candidate_scores(ap.parse_args(argv).folder).items():
        for name, score in cands.items():
            print(f"{algo:>16} {name:<40} {score:9.1f}")
    return 0


def rule_of(value: TuningRule | dict[str, Any] | None) -> TuningRule | None:
    """A protocol's `tuning` field as a rule (a dict after `asdict`)."""
    if value is None or isinstance(value, TuningRule):
        return value
    d = dict(value)
    d["splits"] = {k: tuple(v) for k, v in d.get("splits", {}).items()} or TuningRule().splits
    return from_json(TuningRule, d)


def _merged(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """TrainConfig overrides `extra` over `base`, their `sac` entries merged."""
    out = {**base, **extra}
    if "sac" in base or "sac" in extra:
        out["sac"] = {**base.get("sac", {}), **extra.get("sac", {})}
    return out


def chosen_kl(choice: str) -> float:
    """The KL weight a `Protocol.kl_choice` names ("FILE#RULE"): the vae.kl_weight of the variant the rule picked
    in that relabel-check result. ValueError when the file, the rule or the setting is not there."""
    import cogol_ros

    path, _, rule = choice.partition("#")
    # a checkout-relative path: from the working directory (a run from the checkout, an installed package), else
    # beside the package (imported from a checkout elsewhere)
    file = next((f for f in (Path(path), Path(cogol_ros.__file__).resolve().parents[1] / path) if f.is_file()),
                Path(path).resolve())
    if not file.is_file() or not rule:
        raise ValueError(f"kl_choice {choice!r}: needs FILE#RULE with FILE a relabel-check result (scripts/"
                         f"relabel_check.py --out FILE); {file} is not there" if not file.is_file() else
                         f"kl_choice {choice!r}: name the rule after '#'")
    result = json.loads(file.read_text())
    if not result.get("complete"):
        raise ValueError(f"kl_choice {choice!r}: {path} is not complete (a sweep still running, or cut short)")
    picks = result.get("choice", {})
    if rule not in picks:
        raise ValueError(f"kl_choice {choice!r}: {path} has no choice {rule!r} (it has {sorted(picks)})")
    settings = dict(item.split("=", 1) for item in picks[rule].split(","))
    if "vae.kl_weight" not in settings:
        raise ValueError(f"kl_choice {choice!r}: the pick {picks[rule]!r} sets no vae.kl_weight")
    return float(settings["vae.kl_weight"])


def tuned_protocol(exp: Protocol, out_dir: str | Path) -> tuple[Protocol, dict[str, Any] | None]:
    """The protocol its runs train under: with `exp.kl_choice` the KL weight its rule picked; with `exp.tuning`,
    the fair tuning stage runs first (into out_dir/tuning/, finished candidates reused) and each algorithm's
    choice goes into a copy's `per_algo`. Returns (that copy, the tuning result or None). `exp` itself is left
    as written, so the result records the protocol and the tuning result records the choices."""
    from dataclasses import replace

    if exp.kl_choice is not None:  # the chosen weight, also where the protocol writes its VAE out (inventory)
        kl, over = chosen_kl(exp.kl_choice), dict(exp.train_overrides)
        if "vae" in over:
            over["vae"] = {**over["vae"], "kl_weight": kl}
        exp = replace(exp, kl_weight=kl, train_overrides=over)
    if exp.tuning is None:
        return exp, None
    tuned = tune(exp, Path(out_dir) / "tuning", rule_of(exp.tuning))
    return replace(exp, per_algo={a: _merged(exp.per_algo.get(a, {}), tuned["overrides"][a]) for a in exp.algos}), tuned


__all__ = ["STAGES", "TuningRule", "candidate_name", "candidate_scores", "chosen_kl", "rule_of", "tune",
           "tuned_protocol"]


if __name__ == "__main__":
    raise SystemExit(main())
