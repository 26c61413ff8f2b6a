"""`python -m lab.reproduce.lost_sales_learned`: one model trained once over a distribution of lost-sales problems, then
scored cold on the 16 instances of Lyu, Zhang & Xin (2024) as the literature scores them.

The protocol (`LostSalesLearnedExperiment`) was written and committed before any learned policy was evaluated
on the 16 instances; they are test only: no training, tuning or choice looks at them. Steps:

1. train the rollout learner (`rollout_pi`) and every algorithm of `algos` (the trainer's
   table: COGOL, COGOL without off-dynamics data, Situational RL, the oracle told z) once over `problems`, one
   run per (algo, seed), resumable from its resume file; seed by seed, each seed scored (step 2) before the next
   trains, so that a finished seed's eval/ files can be committed while a long protocol goes on;
2. evaluate each trained policy on every instance (`evaluate_instance`): cold start, censored sales, mean profit
   p x sales - h x on hand over the first T periods on the *same* demand matrices as the lyu16 rules (their
   seeds: `cold_matrix`, `long_run_matrix`), so differences with CBS tuned on the true parameters and with the
   online KM-CBS rule are paired per trajectory; and the long-run cost per period after a warm-up;
3. the benchmark's summary block per (instance, T), from the committed lyu16 rule results (never re-tuned):
   their per-trajectory profits are recomputed once from the committed levels and the online rule's seed
   (`rule_trajectories`, checked against the committed means) and cached beside the result.

`cogol reproduce lost-sales-learned` runs every row; `python -m lab.reproduce.lost_sales_learned --rows A,B`
runs some of them into the same folder (the committed result holds the rows run so far).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from cogol_ros.envs.lost_sales_env import z_of
from cogol_ros.envs.lost_sales_problems import ProblemDistribution
from cogol_ros.inventory.lost_sales_benchmark import INSTANCES, PUBLISHED_ONLINE, Instance, instance
from cogol_ros.inventory.lost_sales_rules import NO_LIMIT, simulate_cbs
from cogol_ros.inventory.online_cbs import OnlineCBSConfig, run_online_cbs
from lab.reproduce.lost_sales import Z95, LostSalesExperiment
from lab.reproduce.results import write_result

RULES_DIR = "lab/results/lost-sales/lyu16"
"""The committed lyu16 result the learned rows are compared with."""
RULE_KEYS = ("cbs_true", "bs_true", "online_rule")
HINDSIGHT_ROWS = {"hindsight": True, "hindsight-no-belief": False}
"""The hindsight learner's rows: run name -> whether it sees COGOL's belief."""
ROW_PAIRS = (("hindsight", "hindsight-no-belief"), ("cogol", "situational"), ("cogol", "cogol-no-offdyn"),
             ("cogol-no-offdyn", "situational"), ("oracle", "cogol"))
"""The rows compared with each other (beside each against the online rule), where both are scored: one ingredient
apart each (the belief under the hindsight learner; under SAC the belief with relabelling, relabelling, the belief
alone, and being told z)."""


BELIEF_SEEDS_VAE = {"decoder_target": "level", "latent_dim": 8, "kl_weight": 0.01}
"""The belief of protocol "lyu16-belief-seeds": check "belief-kl"'s best setting (KL 0.01, one reconstruction
step, 1500 updates, 8 latents, the decoder reading all of c_t-1; `rollout_check.chosen_setting`)."""
BELIEF_CLAIMS = (
    {"name": "the belief helps from a cold start (T = 200)", "a": "hindsight", "b": "hindsight-no-belief", "T": 200},
    {"name": "the belief helps over T = 2000", "a": "hindsight", "b": "hindsight-no-belief", "T": 2000},
)
"""The claims of "lyu16-belief-seeds", listed before its run: the hindsight learner with the belief earns more
per period than without it, averaged over the 16 instances, paired by training seed."""


@dataclass
class LostSalesLearnedExperiment:
    """The learned rows of the lost-sales benchmark: training distribution (`problems`), learner settings (SAC,
    the rollout learner, the hindsight learner), evaluation (the lyu16 protocol's trajectories), all fixed before any
    evaluation on the 16 instances. Why each choice: docs/results/lost-sales.md, appendix P.
    """

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {
        "lyu16-learned": {},
        "lyu16-belief-seeds": {"seeds": (0, 1, 2, 3, 4), "algos": (), "rollout_pi": None,
                               "hindsight": {"belief_settings": {"vae": BELIEF_SEEDS_VAE}}, "claims": BELIEF_CLAIMS},
    }
    """"lyu16-learned": the class's defaults (2124fa0). "lyu16-belief-seeds" (does the belief matter, written and
    committed before its run): the hindsight rows only, 5 training seeds each, the belief `BELIEF_SEEDS_VAE`, the
    claims `BELIEF_CLAIMS` (docs/results/lost-sales.md, appendix P)."""
    BASE: ClassVar[str] = "lyu16-learned"
    HEADLINE: ClassVar[str] = "lyu16-learned"

    problems: dict[str, Any] = field(default_factory=lambda: ProblemDistribution().to_dict())
    algos: tuple[str, ...] = ("cogol", "cogol-no-offdyn", "situational", "oracle")
    seeds: tuple[int, ...] = (0,)
    steps: int = 400_000
    num_envs: int = 16
    updates_per_step: float = 0.25
    learning_starts: int = 8_000
    episode_length: int = 500
    hidden: tuple[int, ...] = (256, 256)
    gamma: float = 0.99
    reward_scale: float = 0.1
    num_offline_per_z: int = 16
    vae: dict[str, Any] = field(default_factory=lambda: {"decoder_target": "level", "latent_dim": 2})
    vae_pretrain_steps: int = 500
    vae_updates_per_episode: int = 10
    train_overrides: dict[str, Any] = field(default_factory=dict)
    """Extra TrainConfig fields (tests use tiny budgets)."""
    rollout_pi: dict[str, Any] | None = field(default_factory=dict)
    """RolloutPIConfig fields over its defaults (its problems are `problems`); None: no rollout learner."""
    hindsight: dict[str, Any] | None = field(default_factory=dict)
    """HindsightConfig fields over its defaults (its problems are `problems`): the rows "hindsight" (COGOL's
    belief) and "hindsight-no-belief" (the same learner without it); None: neither."""
    instances: tuple[str, ...] = tuple(INSTANCES)
    rules_dir: str = RULES_DIR
    long_run_trajectories: int = 200
    claims: tuple[dict[str, Any], ...] = ()
    """A confirmatory protocol's claims, listed before its run: {"name", "a", "b", "T"}, each "a - b > 0" in mean
    profit per period over the first T periods, averaged over the instances, paired by training seed (`seed_claims`);
    Holm over them. (): none."""
    workers: int = 1
    """Training runs one at a time (one torch thread): the machine is shared."""
    version: str = BASE

    def __post_init__(self):
        self.algos, self.seeds, self.instances = tuple(self.algos), tuple(self.seeds), tuple(self.instances)
        self.claims = tuple(dict(c) for c in self.claims)
        rows = set(row_names(self))
        for c in self.claims:
            if set(c) != {"name", "a", "b", "T"} or not {c["a"], c["b"]} <= rows or \
                    str(c["T"]) not in map(str, self.rules.horizons):
                raise ValueError(f"lost-sales-learned: a claim is {{name, a, b, T}} over rows {sorted(rows)} and a T "
                                 f"of {self.rules.horizons}, got {c}")
        if self.claims and len(self.seeds) < 2:
            raise ValueError("lost-sales-learned: claims pair training seeds, so they need >= 2 seeds")
        self.hidden = tuple(self.hidden)
        ProblemDistribution.of(self.problems)
        for i in self.instances:
            instance(i)
        self.rollout_config()
        self.hindsight_config(True)
        for name in ("steps", "num_envs", "episode_length", "long_run_trajectories", "num_offline_per_z"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"lost-sales-learned: {name} must be >= 1, got {getattr(self, name)}")

    @property
    def rules(self) -> LostSalesExperiment:
        """The lyu16 protocol whose samples and rules this one is paired with."""
        return LostSalesExperiment()

    def env_kwargs(self) -> dict[str, Any]:
        """The training env's kwargs (lost_sales): the distribution, censored, with the recorder."""
        return {"problems": ProblemDistribution.of(self.problems).to_dict(),
                "observation": "censored", "recorder": "base_stock", "episode_length": self.episode_length}

    def rollout_config(self, seed: int = 0):
        """The rollout learner's config (None without one)."""
        from lab.rollout_pi import RolloutPIConfig

        if self.rollout_pi is None:
            return None
        return RolloutPIConfig(**{"problems": ProblemDistribution.of(self.problems).to_dict(), "seed": int(seed),
                                  **self.rollout_pi})

    def hindsight_config(self, belief: bool, seed: int = 0):
        """The hindsight learner's config, with or without the belief (None without the learner)."""
        from cogol_ros.inventory.hindsight_po import HindsightConfig
        from cogol_ros.learn.censored_belief import BELIEF_FIELDS

        if self.hindsight is None:
            return None
        shared = {k: v for k, v in (self.rollout_pi or {}).items() if k in BELIEF_FIELDS}
        return HindsightConfig(**{"problems": ProblemDistribution.of(self.problems).to_dict(), "seed": int(seed),
                                  "belief": belief, "belief_settings": shared, **self.hindsight})

    def train_config(self, algo: str, seed: int):
        from cogol_ros.learn.sac import SACConfig
        from cogol_ros.learn.trainer import TrainConfig
        from cogol_ros.learn.vae import VAEConfig
        from cogol_ros.envs import get_spec

        kw = self.env_kwargs()
        spec = get_spec("lost_sales", **kw)
        base = {"env": "lost_sales", "algo": algo, "total_steps": self.steps, "num_envs": self.num_envs,
                "seed": int(seed), "learning_starts": self.learning_starts, "updates_per_step": self.updates_per_step,
                "env_kwargs": kw, "num_offline_per_z": self.num_offline_per_z,
                "vae_pretrain_steps": self.vae_pretrain_steps, "vae_updates_per_episode": self.vae_updates_per_episode,
                "sac": SACConfig(hidden=self.hidden, gamma=self.gamma, reward_scale=self.reward_scale),
                "vae": VAEConfig(situation_dim=spec.situation_dim, **self.vae)}
        base.update(self.train_overrides)
        return TrainConfig(**base)


# -- the rules' samples, paired ------------------------------------------------------------------------------
def _streams(exp: LostSalesExperiment, index: int) -> list[np.random.Generator]:
    """The four generators of `lost_sales._samples` (tune, select, long run, cold start), spawned the same way."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence([exp.seed, index]).spawn(4)]


def cold_matrix(inst: Instance, exp: LostSalesExperiment, index: int) -> np.ndarray:
    """`lost_sales._samples(...)["cold"]` without drawing the other three: the cold-start demand of the rules."""
    return inst.demand.sample((exp.trajectories, max(exp.horizons)), _streams(exp, index)[3])


def long_run_matrix(inst: Instance, exp: LostSalesExperiment, index: int, rows: int) -> np.ndarray:
    """The first `rows` trajectories of `lost_sales._samples(...)["long_run"]` (row-major draws: the same values)."""
    return inst.demand.sample((rows, exp.periods + exp.warmup), _streams(exp, index)[2])


def rule_trajectories(inst: Instance, exp: LostSalesExperiment, committed: dict[str, Any],
                      cold: np.ndarray) -> dict[str, dict[int, np.ndarray]]:
    """Per-trajectory cold-start profits of BS and CBS at the committed tuned levels and of the online rule with
    the committed config, on the cold matrix; each mean must equal the committed one (the same runs)."""
    t = committed["tuned"]
    run = simulate_cbs(cold, inst.lead_time, inst.holding, inst.penalty,
                       [t["base_stock"]["level"], t["capped_base_stock"]["level"]],
                       [NO_LIMIT, t["capped_base_stock"]["cap"]], 0, exp.horizons)
    online = run_online_cbs(cold, inst.lead_time, inst.holding, inst.penalty, exp.horizons,
                            OnlineCBSConfig(**exp.online))
    out = {"bs_true": {h: run.profit_prefix[h][0] for h in exp.horizons},
           "cbs_true": {h: run.profit_prefix[h][1] for h in exp.horizons},
           "online_rule": {h: online.profit_prefix[h] for h in exp.horizons}}
    for key, per in out.items():
        for h, values in per.items():
            want = committed["cold_start_profit"][str(h)][key]
            if not np.isclose(values.mean(), want, rtol=0, atol=1e-9 * max(1.0, abs(want))):
                raise RuntimeError(f"{inst.id}: {key} at T = {h} gives {values.mean():.6f}, the committed result "
                                   f"{want:.6f}: not the committed run (seeds or code changed)")
    return out


def load_rules(rules_dir: str | Path, instance_id: str) -> dict[str, Any]:
    path = Path(rules_dir) / "instances" / f"{instance_id}.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: the committed lyu16 rule result (cogol reproduce lost-sales) is missing")
    return json.loads(path.read_text())["result"]


def cached_rule_trajectories(cache_dir: Path, inst: Instance, exp: LostSalesExperiment, committed: dict,
                             cold: np.ndarray) -> dict[str, dict[int, np.ndarray]]:
    """`rule_trajectories`, computed once per instance into cache_dir/<id>.npz (the online rule takes minutes)."""
    path = cache_dir / f"{inst.id}.npz"
    if path.exists():
        with np.load(path) as f:
            return {k: {h: f[f"{k}_{h}"] for h in exp.horizons} for k in RULE_KEYS}
    out = rule_trajectories(inst, exp, committed, cold)
    cache_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **{f"{k}_{h}": v for k, per in out.items() for h, v in per.items()})
    return out


# -- a policy on an instance ---------------------------------------------------------------------------------
def _instance_env(inst: Instance, demand: np.ndarray, env_kwargs: dict[str, Any]):
    from cogol_ros.envs import make_vec
    from cogol_ros.envs.csmdp import ReplaySource

    kw = {k: v for k, v in env_kwargs.items() if k not in ("problems", "recorder", "episode_length")}
    env = make_vec("lost_sales", num_envs=len(demand), z=np.array(z_of(inst.demand)),
                   autoreset=False, episode_length=demand.shape[1], lead_time=inst.lead_time,
                   lost_sales_penalty=inst.penalty, holding_cost=inst.holding, **kw)
    return env, ReplaySource(demand[:, :, None])


def run_policy(policy, inst: Instance, demand: np.ndarray, env_kwargs: dict[str, Any],
               horizons: tuple[int, ...] = (), warmup: int = 0, history: np.ndarray | None = None) -> dict[str, Any]:
    """A policy (`Policy`, or any `evaluate.Acting`) from a cold start on every row of `demand` (N, T), its
    belief reset first and then, with `history` (N, H, situation dim), given those situations (`update_belief`:
    an offline record before deployment): per-trajectory mean profit over the first T periods of `horizons`, and
    the mean cost per period after `warmup` ("cost")."""
    n, length = demand.shape
    env, source = _instance_env(inst, demand, env_kwargs)
    policy = policy.with_streams(n) if policy.num_streams != n else policy
    obs, info = env.reset(seed=0, options={"situation_source": source})
    policy.reset()
    for t in range(0 if history is None else history.shape[1]):
        policy.update_belief(history[:, t])
    profit, cost = np.zeros(n), np.zeros(n)
    prefix = {}
    for t in range(length):
        action = policy.step(obs["state"], obs["situation"], z=info["z"])
        obs, _, _, _, info = env.step(action)
        profit += info["profit"]
        if t >= warmup:
            cost += info["cost"]
        if t + 1 in horizons:
            prefix[t + 1] = profit / (t + 1)
    return {"profit_prefix": prefix, "cost": cost / max(length - warmup, 1)}


def _mean_se(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(len(x)))


def evaluate_instance(policy, name: str, inst: Instance, exp: LostSalesLearnedExperiment,
                      rules: dict[str, dict[int, np.ndarray]], env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """One policy on one instance: cold-start profits per T with paired differences against each rule, and the
    long-run cost (the rules' long-run matrices, first `long_run_trajectories` rows, after their warm-up)."""
    lyu = exp.rules
    index = list(INSTANCES).index(inst.id)
    cold = run_policy(policy, inst, cold_matrix(inst, lyu, index), env_kwargs, lyu.horizons)
    long = run_policy(policy, inst, long_run_matrix(inst, lyu, index, exp.long_run_trajectories), env_kwargs,
                      warmup=lyu.warmup)
    rows = {}
    for h in lyu.horizons:
        mine = cold["profit_prefix"][h]
        row = dict(zip((name, name + "_se"), _mean_se(mine)))
        for key in RULE_KEYS:
            row[f"{name}_minus_{key}"], row[f"{name}_minus_{key}_se"] = _mean_se(mine - rules[key][h])
        row["published_online"] = PUBLISHED_ONLINE[inst.id].get(h)
        rows[str(h)] = row
    c, se = _mean_se(long["cost"])
    return {"policy": name, "cold_start_profit": rows,
            "long_run_cost": {"mean": c, "se": se, "trajectories": exp.long_run_trajectories,
                              "periods": lyu.periods, "warmup": lyu.warmup}}


def summary(per_policy: dict[str, dict[str, dict[str, Any]]], exp: LostSalesLearnedExperiment) -> dict[str, Any]:
    """The benchmark's summary block: {"instances": {id: {"bs_cost", "cbs_cost", "<name>_cost", "profit": {T: {"<name>",
    "<name>_se", paired differences, "cbs_true", "online_rule", ...}}}}, "cells_above_published": {name: n}}; a
    cell counts when the policy's 95% lower bound is above the best published online method."""
    table, above = {}, {name: 0 for name in per_policy}
    cells = 0
    for iid in exp.instances:
        committed = load_rules(exp.rules_dir, iid)
        row = {"bs_cost": committed["long_run_cost"]["base_stock"]["mean"],
               "cbs_cost": committed["long_run_cost"]["capped_base_stock"]["mean"], "profit": {}}
        for name, per in per_policy.items():
            if iid in per:
                row[f"{name}_cost"] = per[iid]["long_run_cost"]["mean"]
                row[f"{name}_cost_se"] = per[iid]["long_run_cost"]["se"]
        for h, rule_row in committed["cold_start_profit"].items():
            cell = {k: rule_row[k] for k in ("cbs_true", "cbs_true_se", "online_rule", "online_rule_se",
                                             "bs_true", "published_online")}
            cells += rule_row["published_online"] is not None
            for name, per in per_policy.items():
                if iid not in per:
                    continue
                mine = per[iid]["cold_start_profit"][h]
                cell.update({k: v for k, v in mine.items() if k != "published_online"})
                if rule_row["published_online"] is not None:
                    above[name] += int(mine[name] - Z95 * mine[name + "_se"] > rule_row["published_online"])
            row["profit"][h] = cell
        table[iid] = row
    out = {"instances": table, "cells_above_published": above, "cells": cells}
    for name, per in per_policy.items():
        done = [i for i in exp.instances if i in per]
        if not done:
            continue
        last = str(max(exp.rules.horizons))
        gaps = [per[i]["cold_start_profit"][last][name] / table[i]["profit"][last]["cbs_true"] - 1.0 for i in done]
        costs = [per[i]["long_run_cost"]["mean"] / table[i]["cbs_cost"] - 1.0 for i in done]
        out.setdefault("relative_to_cbs", {})[name] = {
            "T": int(last), "profit_at_T_mean_relative": float(np.mean(gaps)),
            "long_run_cost_mean_relative": float(np.mean(costs)), "instances": len(done)}
    out["paired_over_instances"] = paired_over_instances(out, per_policy, exp)
    return out


def paired_over_instances(block: dict[str, Any], per_policy: dict[str, dict[str, Any]],
                          exp: LostSalesLearnedExperiment) -> dict[str, dict[str, Any]]:
    """"a-b" -> T -> `analysis.stats.paired_difference` of the mean profits over the instances both have (each
    instance one pair, so the interval is over instances): every row against the online rule, and the rows that
    differ in one ingredient (`ROW_PAIRS`, where both are scored)."""
    from cogol_ros.analysis.stats import paired_difference

    pairs = [(name, "online_rule") for name in per_policy]
    pairs += [(a, b) for a, b in ROW_PAIRS if a in per_policy and b in per_policy]
    out: dict[str, dict[str, Any]] = {}
    for a, b in pairs:
        ids = [i for i in exp.instances if i in per_policy[a] and (b not in per_policy or i in per_policy[b])]
        if len(ids) < 2:
            continue
        out[f"{a}-{b}"] = {h: paired_difference([block["instances"][i]["profit"][h][a] for i in ids],
                                                [block["instances"][i]["profit"][h][b] for i in ids])
                           for h in block["instances"][ids[0]]["profit"]}
    return out


def seed_claims(per_policy: dict[str, dict[str, dict[str, Any]]], exp: LostSalesLearnedExperiment,
                alpha: float = 0.05) -> dict[str, Any]:
    """`summary.confirmatory` of a protocol with `claims`: per claim and training seed k, row a's and row b's mean
    profit per period over the first T periods, averaged over the instances both have scored; the claim is their
    paired difference over the seeds (`analysis.stats.paired_difference`: t interval, two-sided p), Holm over the
    listed claims; it holds where p_holm < alpha and the mean is above 0. Each seed is one pair, so the interval
    includes the variation between training runs (of the belief too: each seed trains its own)."""
    from cogol_ros.analysis.stats import holm, paired_difference

    rows = []
    for c in exp.claims:
        names = {r: [policy_name(exp, f"{r}/seed{k}") for k in exp.seeds] for r in (c["a"], c["b"])}
        ids = [i for i in exp.instances if all(i in per_policy.get(n, {}) for ns in names.values() for n in ns)]
        if not ids:
            raise ValueError(f"claim {c['name']!r}: no instance scored for every seed of {c['a']} and {c['b']}")
        h = str(c["T"])
        value = {r: [float(np.mean([per_policy[n][i]["cold_start_profit"][h][n] for i in ids])) for n in ns]
                 for r, ns in names.items()}
        d = paired_difference(value[c["a"]], value[c["b"]])
        rows.append({"name": c["name"], "comparison": f"{c['a']}-{c['b']}", "where": f"T = {h}, {len(ids)} instances",
                     "mean": d["mean"], "ci95": d["ci95"], "p": d["p"], "n": d["n"], "per_seed": {
                         r: dict(zip(map(str, exp.seeds), v)) for r, v in value.items()}})
    for row, p_adj in zip(rows, holm([r["p"] for r in rows])):
        row["p_holm"] = p_adj
        row["holds"] = bool(p_adj < alpha and row["mean"] > 0)
    return {"protocol": exp.version, "alpha": alpha, "claims": rows}


# -- the run -------------------------------------------------------------------------------------------------
def row_names(exp: LostSalesLearnedExperiment) -> tuple[str, ...]:
    """Every row the protocol trains: the rollout learner, the hindsight rows, the SAC algorithms."""
    return (("rollout-pi",) if exp.rollout_pi is not None else ()) + \
        (tuple(HINDSIGHT_ROWS) if exp.hindsight is not None else ()) + tuple(exp.algos)


def run_config(exp: LostSalesLearnedExperiment, row: str, seed: int) -> dict[str, Any]:
    """The training config of one (row, seed) as its train.json records it (JSON): what a scored run must match."""
    if row == "rollout-pi":
        cfg = asdict(exp.rollout_config(seed))
    elif row in HINDSIGHT_ROWS:
        cfg = asdict(exp.hindsight_config(HINDSIGHT_ROWS[row], seed))
    else:
        cfg = exp.train_config(row, seed).to_dict()
    return json.loads(json.dumps(cfg, default=list))


def policy_name(exp: LostSalesLearnedExperiment, run: str) -> str:
    """A run's row name in the result ("<row>" with one seed, else "<row>/seed<k>")."""
    return run.split("/")[0] if len(exp.seeds) == 1 else run


def _eval_part(out: Path, name: str, iid: str) -> Path:
    return out / "eval" / name.replace("/", "_") / f"{iid}.json"


def scored(out: Path, exp: LostSalesLearnedExperiment, run: str, config: dict[str, Any]) -> bool:
    """Whether every instance has this run's evaluation, made from a run of this config (the committed eval/
    JSONs: a fresh clone neither trains nor scores it again)."""
    parts = [_eval_part(out, policy_name(exp, run), iid) for iid in exp.instances]
    return all(p.exists() and json.loads(p.read_text()).get("run_config") == config for p in parts)


def train_runs(out: Path, exp: LostSalesLearnedExperiment, rows: tuple[str, ...] | None = None,
               seeds: tuple[int, ...] | None = None) -> dict[str, Path | None]:
    """Every (row, seed) of `rows` (default: all of `row_names`) and `seeds` (default: the protocol's) trained to
    its budget (resuming a run that has a resume file); returns the policy paths by run name ("<row>/seed<k>"),
    None for a run already `scored`."""
    import torch

    from cogol_ros.inventory.hindsight_po import train_hindsight
    from lab.rollout_pi import train_rollout_pi
    from cogol_ros.learn.trainer import train

    torch.set_num_threads(1)  # one process, one thread: the machine is shared
    rows = row_names(exp) if rows is None else tuple(rows)
    unknown = set(rows) - set(row_names(exp))
    if unknown:
        raise ValueError(f"lost-sales-learned: no rows {sorted(unknown)} in this protocol; it has "
                         f"{', '.join(row_names(exp))}")
    paths: dict[str, Path | None] = {}
    for row in (r for r in row_names(exp) if r in rows):
        for seed in exp.seeds if seeds is None else seeds:
            run, folder = f"{row}/seed{seed}", out / "runs" / row / f"seed{seed}"
            if scored(out, exp, run, run_config(exp, row, seed)):
                paths[run] = None
                continue
            if row == "rollout-pi":
                paths[run] = train_rollout_pi(exp.rollout_config(seed), folder, progress=True)
            elif row in HINDSIGHT_ROWS:
                shared = out / "runs" / "rollout-pi" / f"seed{seed}" / "belief.safetensors"
                paths[run] = train_hindsight(exp.hindsight_config(HINDSIGHT_ROWS[row], seed), folder, shared,
                                             progress=True)
            else:
                cfg, done = exp.train_config(row, seed), folder / "train.json"
                if done.exists() and (folder / "policy.safetensors").exists():
                    saved = json.loads(done.read_text())
                    if saved["config"] == run_config(exp, row, seed) and \
                            saved["history"] and saved["history"][-1]["step"] >= cfg.total_steps:
                        paths[run] = folder / "policy.safetensors"
                        continue
                paths[run] = Path(train(cfg, folder, resume=True, progress=False, tensorboard=False))
    return paths


def evaluate_runs(out: Path, exp: LostSalesLearnedExperiment, policies: dict[str, Any],
                  env_kwargs: dict[str, Any], configs: dict[str, dict[str, Any]]
                  ) -> dict[str, dict[str, dict[str, Any]]]:
    """Each named policy on each instance, one JSON per (policy, instance) under out/eval/, kept with the run's
    config (`configs[name]`) and reused while it matches (resumable; a policy None must have them all)."""
    lyu = exp.rules
    per_policy: dict[str, dict[str, dict[str, Any]]] = {name: {} for name in policies}
    for iid in exp.instances:
        inst = instance(iid)
        rules = None
        for name, policy in policies.items():
            part = _eval_part(out, name, iid)
            if part.exists():
                saved = json.loads(part.read_text())
                if saved.get("run_config") == configs[name]:
                    per_policy[name][iid] = saved
                    continue
            if policy is None:
                raise RuntimeError(f"{part}: no evaluation of this run's config, and no policy to make one")
            if rules is None:
                index = list(INSTANCES).index(iid)
                rules = cached_rule_trajectories(out / "rule_trajectories", inst, lyu, load_rules(exp.rules_dir, iid),
                                                 cold_matrix(inst, lyu, index))
            t0 = time.perf_counter()
            res = evaluate_instance(policy, name, inst, exp, rules, env_kwargs)
            res["wall_seconds"] = time.perf_counter() - t0
            res["run_config"] = configs[name]
            part.parent.mkdir(parents=True, exist_ok=True)
            part.write_text(json.dumps(res, separators=(",", ":")))
            per_policy[name][iid] = res
    return per_policy


def plot(result: dict[str, Any], path: Path) -> None:
    """Per instance and T: each scored row's and the online rule's mean profit minus the best published online
    method (95% intervals), and the long-run cost relative to CBS with the true parameters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["summary"]
    ids = list(s["instances"])
    names = list(result["per_policy"])
    x = np.arange(len(ids))
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5))
    ax = axes[0]
    keys = ["online_rule"] + names
    horizons = list(next(iter(s["instances"].values()))["profit"])
    for j, key in enumerate(keys):
        for k, t in enumerate(horizons):
            cells = [s["instances"][i]["profit"][t] for i in ids]
            gap = [c.get(key, np.nan) - c["published_online"] if c["published_online"] is not None else np.nan
                   for c in cells]
            err = [Z95 * c.get(key + "_se", np.nan) for c in cells]
            ax.errorbar(x + (j - (len(keys) - 1) / 2) * 0.18 + (k - 1.5) * 0.035, gap, yerr=err, fmt="o", ms=2.5,
                        lw=0.7, color=f"C{j}", alpha=0.45 + 0.15 * k, label=f"{key}, T = {t}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(x, ids, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("profit - best published online")
    ax.set_title("cold start, censored sales: mean profit over the first T periods minus Lyu et al.'s best "
                 "(TED Table 2)")
    ax.legend(fontsize=6, ncol=len(keys))
    ax = axes[1]
    for j, name in enumerate(names):
        rel = [100 * (s["instances"][i].get(f"{name}_cost", np.nan) / s["instances"][i]["cbs_cost"] - 1.0) for i in ids]
        ax.plot(x + (j - (len(names) - 1) / 2) * 0.15, rel, "s", color=f"C{j + 1}", label=name)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(x, ids, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("long-run cost vs CBS true (%)")
    ax.set_title("long run (after the warm-up): cost per period relative to CBS tuned with the true demand")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_lost_sales_learned(out_dir: str | Path, exp: LostSalesLearnedExperiment | None = None,
                           rows: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Train (resuming), evaluate on the 16 instances (resuming), write lost-sales-learned.json; `rows` (default
    all) limits a run to some rows: the result then holds those and every other row already scored in out_dir
    (its eval/ files, of this protocol's config), so partial runs, one after another or side by side, add up."""
    from cogol_ros.inventory.hindsight_po import HindsightPolicy
    from cogol_ros.learn.policy import Policy
    from lab.rollout_pi import RolloutPolicy

    t0 = time.perf_counter()
    exp = exp or LostSalesLearnedExperiment()
    out = Path(out_dir)

    def loader(name: str):
        kind = name.split("/")[0]
        return RolloutPolicy if kind == "rollout-pi" else HindsightPolicy if kind in HINDSIGHT_ROWS else Policy

    def configs(paths: dict[str, Any]) -> dict[str, dict[str, Any]]:
        return {policy_name(exp, run): run_config(exp, run.split("/")[0], int(run.rsplit("seed", 1)[1]))
                for run in paths}

    every: dict[str, Any] = {}
    for seed in exp.seeds:  # seed by seed, each scored before the next trains: a finished seed's eval/ files
        paths = train_runs(out, exp, rows, seeds=(seed,))  # can be committed while a later seed trains
        policies = {policy_name(exp, run): None if p is None else loader(run).load(p) for run, p in paths.items()}
        evaluate_runs(out, exp, policies, exp.env_kwargs(), configs(paths))
        every.update(paths)
    for row in row_names(exp):  # a partial run (`rows`) keeps the rows an earlier run scored into this folder
        for seed in exp.seeds:
            run = f"{row}/seed{seed}"
            if run not in every and scored(out, exp, run, run_config(exp, row, seed)):
                every[run] = None
    per_policy = evaluate_runs(out, exp, dict.fromkeys(policy_name(exp, r) for r in every), exp.env_kwargs(),
                               configs(every))
    per_policy = {n: {i: {k: v for k, v in r.items() if k != "run_config"} for i, r in per.items()}
                  for n, per in per_policy.items()}  # each eval/ file keeps it; the protocol says it once
    result = {"experiment": "lost-sales-learned", "protocol": json.loads(json.dumps(asdict(exp), default=list)),
              "rules_dir": exp.rules_dir, "per_policy": per_policy, "summary": summary(per_policy, exp),
              "wall_seconds": time.perf_counter() - t0}
    if exp.claims:
        result["summary"]["confirmatory"] = seed_claims(per_policy, exp)
    write_result(out, result, lambda p: plot(result, p))
    return result


def main(argv=None) -> int:
    """Run the protocol into --out (default its folder beside the lyu16 result), resuming what is there."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m lab.reproduce.lost_sales_learned", description=main.__doc__)
    ap.add_argument("--out", default="lab/results/lost-sales-learned/lyu16-learned")
    ap.add_argument("--rows", default=None, help="comma separated rows to train and score (default all: "
                    f"{', '.join(row_names(LostSalesLearnedExperiment()))}): a partial run into the same folder, "
                    "resumable")
    a = ap.parse_args(argv)
    exp = LostSalesLearnedExperiment()
    rows = None if a.rows is None else tuple(x for x in a.rows.split(",") if x)
    result = run_lost_sales_learned(a.out, exp, rows)
    for name, n in result["summary"]["cells_above_published"].items():
        print(f"{name:>16}: above the best published online method in {n} of {result['summary']['cells']} cells")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def markdown_table(result: dict[str, Any]) -> str:
    """docs/results.md's table of the learned rows: per policy, cells above the best published online method,
    the mean profit relative to CBS with the true parameters at the longest T and the long-run cost relative to
    CBS's, averaged over the instances scored."""
    s = result["summary"]
    out = [f"| policy | cells above published (of {s['cells']}) | profit at T = {max(LostSalesExperiment().horizons)} "
           "vs CBS true | long-run cost vs CBS true | instances |", "|---|---|---|---|---|"]
    for name, n in s["cells_above_published"].items():
        rel = s.get("relative_to_cbs", {}).get(name)
        if rel is None:
            continue
        out.append(f"| {name} | {n} | {100 * rel['profit_at_T_mean_relative']:+.2f}% | "
                   f"{100 * rel['long_run_cost_mean_relative']:+.2f}% | {rel['instances']} |")
    return "\n".join(out)
