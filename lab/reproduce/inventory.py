"""`cogol reproduce inventory`: COGOL against Situational RL and the classical rules on new demand patterns.

Agents train on the four training demand patterns. They are tested on the five test patterns of the
env and on one more warehouse known only from a CSV demand history: the command writes that history
(from a pattern no learner is told) and then reads it back the way a user's file is read. Its first
half is the history the methods may use: COGOL's off-dynamics data (with generated sequences of the
five test patterns, as in Algorithm 1) and the data the per-pattern references are tuned on; its
second half is held out and replayed to evaluate everyone (demand does not depend on the orders, so a
replay is an exact evaluation).

The classical rules (`cogol_ros.inventory.rules`) come in two kinds. Those a team would deploy without knowing
the new pattern (constant base-stock, capped base-stock, EWMA and seasonal forecast order-up-to) are
tuned on the training patterns' demand, as the agents are trained there, and never told z. The
references know the pattern and are tuned on it: the best constant level per pattern and a forecast
rule told z (its safety factor per pattern), the practical upper reference. Each tuned rule is saved
as a rule file that `load_rule` reads: under out_dir/rules, or (`cogol reproduce`) in the one folder
DIR/inventory/rules/<rule set>/ that every protocol whose rules are the same shares (`rule_set`). Profit is the episode return (revenue -
ordering - holding - lost-sales goodwill); the fill rate is sales over demand.

The agents' learning set-up (`InventoryLearning`) is fixed from the env spec before any result: the
order-up-to action, a normaliser that the random warm-up does not feed, a reward scale from the
spec's profit magnitude, deterministic evaluation.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lab.reproduce.results import write_result
from lab.reproduce.runs import Protocol, timing, versioned, train_runs, z_key
from lab.reproduce.tuning import tuned_protocol
from lab.reproduce.tuning import TuningRule

HISTORY = "history"
"""Table key of the pattern given as a CSV demand history."""


@dataclass
class InventoryLearning:
    """The agents' learning set-up, fixed a priori from the env spec (written before any result of it): the action
    (a residual on the EWMA rule since protocol 4), SAC's discount (0.9 since protocol 5), the normaliser, reward
    scale, evaluation and VAE. Why each part: docs/results/inventory.md, appendix P.
    """

    action: str = "cover_factor"
    normalizer_warmup: bool = False
    reward_scale: float | None = None
    """None: `spec_reward_scale` of the env."""
    evaluation: str = "deterministic"
    decoder: str = "gaussian"
    kl_weight: float = 1.0
    gamma: float = 0.9
    """SAC's discount (protocol 5; protocols 2-4: 0.99, SACConfig's default)."""
    decoder_target: str = "residual"
    """`VAEConfig.decoder_target`: "residual" (protocols 1-5), "level" (the day's demand itself) or
    "level_unread" (the level where the decoder does not read c_t-1, the step where it does)."""
    decoder_reads: str = "all"
    """The channels of c_t-1 the decoder reads: "all" (protocols 1-5) or "calendar" (the calendar channels of the
    env's situation, not the demand: the seasonal level then has to come from the belief)."""
    vae_updates_per_episode: int | None = None
    """The trainer's VAE updates per round of episodes; None: TrainConfig's default (10)."""

    def vae_fields(self, situation_names: tuple[str, ...]) -> dict[str, Any]:
        """The VAEConfig fields this set-up sets beyond the decoder and KL weight (none at the defaults, so the
        runs of protocols 1-5 keep their configs)."""
        out: dict[str, Any] = {}
        if self.decoder_target != "residual":
            out["decoder_target"] = self.decoder_target
        if self.decoder_reads == "calendar":
            out["decoder_channels"] = tuple(i for i, n in enumerate(situation_names) if n.startswith("calendar"))
            if not out["decoder_channels"]:
                raise ValueError(f"InventoryLearning.decoder_reads 'calendar': no calendar channel in {situation_names}")
        elif self.decoder_reads != "all":
            raise ValueError(f"InventoryLearning.decoder_reads must be 'all' or 'calendar', got {self.decoder_reads!r}")
        return out


def spec_reward_scale(env_kwargs: dict[str, Any], config=None) -> float:
    """1 / the revenue of a day at the mean demand level of the training patterns, all SKUs."""
    from cogol_ros.envs import get_spec
    from cogol_ros.envs.inventory import InventoryConfig

    spec = get_spec("inventory", **{k: v for k, v in env_kwargs.items() if k != "config"})
    cfg = config or env_kwargs.get("config") or InventoryConfig()
    return 1.0 / (cfg.price * float(spec.z_set("train")[:, 0].mean()) * spec.action_dim)


FIRST_LEARNING = {"action": "order_quantity", "normalizer_warmup": True, "reward_scale": 1.0, "kl_weight": 0.3,
                  "gamma": 0.99}
"""Protocol 1's learning set-up, before `InventoryLearning` existed: the env's action then (the order itself), the
normaliser fed the warm-up, no reward scale, the trainer's KL weight then, SACConfig's discount."""


CONFIRMATORY_CLAIMS = (
    {"name": "COGOL above Situational RL, test pooled", "a": "cogol", "b": "situational", "where": "test pooled"},
    {"name": "relabelling helps, test pooled", "a": "cogol", "b": "cogol-no-offdyn", "where": "test pooled"},
    {"name": "COGOL above the EWMA rule tuned on the training patterns, test pooled", "a": "cogol",
     "b": "ewma-order-up-to", "where": "test pooled"},
)
"""The claims of protocol "6-confirmatory", listed before its run: "a - b > 0" on the 10 seeds' profits pooled over
the five test patterns and the CSV warehouse (a rule is a fixed reference on the same draws), Holm over the three."""

CONFIRMATORY_KL = "lab/results/inventory/relabel-check-level/relabel_check.json#by_train_separation"
"""Where the confirmatory protocol's KL weight comes from (`Protocol.kl_choice`): the pick of rule
'by_train_separation' among the VAE settings of that relabel check (its command and why: docs/results/inventory.md,
appendix P)."""

CONFIRMATORY_LEARNING = {"decoder_target": "level_unread", "decoder_reads": "calendar", "vae_updates_per_episode": 120}
"""The confirmatory protocol's VAE (`InventoryLearning`): a decoder of the day's demand given the calendar and z, the
calendar's step as the residual, 120 VAE updates per round, fixed from the VAE check without a return read
(docs/results/inventory.md, section 4 and appendix P)."""

CONFIRMATORY_TUNING = TuningRule(gammas=(0.99, 0.9, 0.7), target_entropies=(None, -2.0), updates_per_step=(0.5, 1.0),
                                 seeds=(100, 101), steps=40_000)
"""Its fair tuning stage (`lab.reproduce.tuning`): the same candidates for every agent."""


@dataclass
class InventoryExperiment(Protocol):
    """3 algos x 5 seeds x 40k days on one SKU with a 2-day lead time; 64 evaluation episodes per pattern
    (the field defaults: protocol "5-residual-gamma-0.9", the BASE the others override by name in `VERSIONS`;
    the default, `HEADLINE`, is "6-confirmatory").

    The learning set-up (`learning`) is folded into env_kwargs (the action) and train_overrides
    (normalizer_warmup, sac.reward_scale); overrides given explicitly win."""

    VERSIONS: ClassVar[dict[str, dict[str, Any]]] = {
        "1-order-quantity": {"seeds": (0, 1, 2), "batch_seeds": False, "learning": FIRST_LEARNING},
        "1-order-quantity-100k": {"seeds": (0, 1, 2), "batch_seeds": False, "learning": FIRST_LEARNING,
                                  "steps": 100_000},
        "2-units": {"learning": {"action": "order_up_to", "gamma": 0.99}},
        "2-units-k3": {"learning": {"action": "order_up_to", "gamma": 0.99}, "env_kwargs": {"num_skus": 3}},
        "3-days-of-cover": {"learning": {"action": "days_of_cover", "gamma": 0.99}},
        "3-days-of-cover-k3": {"learning": {"action": "days_of_cover", "gamma": 0.99}, "env_kwargs": {"num_skus": 3}},
        "4-residual": {"learning": {"gamma": 0.99}},
        "4-residual-k3": {"learning": {"gamma": 0.99}, "env_kwargs": {"num_skus": 3}},
        "5-residual-gamma-0.9": {},
        "6-confirmatory": {"seeds": tuple(range(10)), "kl_choice": CONFIRMATORY_KL, "learning": CONFIRMATORY_LEARNING,
                           "tuning": CONFIRMATORY_TUNING, "claims": CONFIRMATORY_CLAIMS},
    }
    """Named protocols, each written before its results: "1-..." the first, "2-units", "3-days-of-cover",
    "4-residual", "5-residual-gamma-0.9" ("-k3": 3 SKUs) and "6-confirmatory" (10 seeds, listed claims, one tuning
    rule, the VAE of `CONFIRMATORY_LEARNING`, KL by training-pattern separation; revised once before any of its
    runs). Why each: docs/results/inventory.md, appendix A.3 and appendix P."""
    BASE: ClassVar[str] = "5-residual-gamma-0.9"
    HEADLINE: ClassVar[str] = "6-confirmatory"
    """The protocol the summary of docs/results.md quotes: the confirmatory one (the shipped checkpoint is its median
    seed, retrained: docs/checkpoints.md)."""

    env: str = "inventory"
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    algos: tuple[str, ...] = ("situational", "cogol-no-offdyn", "cogol")
    """cogol-no-offdyn was added after the first results (cogol below situational) to tell which part
    of COGOL costs profit here; the other arms and every setting are as first run."""
    steps: int = 40_000
    eval_episodes: int = 64
    eval_sets: tuple[str, ...] = ()
    """Evaluated here instead, with profit and fill rate."""
    history_z: tuple[float, ...] = (25.0, 0.6, 91.0, 0.6, 0.3)
    """The pattern behind the CSV history: stronger season than any training pattern, written into the
    CSV's data only (no z columns)."""
    history_episodes: int = 32
    """100-day windows in the CSV: the first half is known history, the second half is held out."""
    history_seed: int = 20_261_213
    offline_per_z: int = 16
    """Generated offline sequences per test pattern for COGOL (besides the known history)."""
    tuning_episodes: int = 256
    """Demand paths per pattern that every rule is tuned on (the same paths for all its candidates)."""
    tuning_grid_points: int = 17
    tuning_rounds: int = 4
    learning: InventoryLearning = field(default_factory=InventoryLearning)
    version: str = BASE

    def __post_init__(self):
        if isinstance(self.learning, dict):
            self.learning = InventoryLearning(**self.learning)
        self.env_kwargs = {"action": self.learning.action, **self.env_kwargs}
        from cogol_ros.envs import get_spec

        scale = self.learning.reward_scale or spec_reward_scale(self.env_kwargs)
        spec = get_spec("inventory", **{k: v for k, v in self.env_kwargs.items() if k != "config"})
        vae = {"situation_dim": spec.situation_dim, "decoder": self.learning.decoder,
               "kl_weight": self.learning.kl_weight, **self.learning.vae_fields(spec.situation_names)}
        updates = {} if self.learning.vae_updates_per_episode is None else {
            "vae_updates_per_episode": self.learning.vae_updates_per_episode}
        self.train_overrides = {"normalizer_warmup": self.learning.normalizer_warmup, **updates, **self.train_overrides,
                                "sac": {"reward_scale": scale, "gamma": self.learning.gamma,
                                        **self.train_overrides.get("sac", {})},
                                "vae": {**vae, **self.train_overrides.get("vae", {})}}


def write_history(out: Path, exp: InventoryExperiment) -> Path:
    """The CSV demand history (no z in it) of exp.history_z."""
    from cogol_ros import data

    gen = data.generate("inventory", np.array([exp.history_z]), exp.history_episodes, seed=exp.history_seed,
                        **exp.env_kwargs)
    path = out / "demand_history.csv"
    data.save_csv(data.SituationData(gen.sequences, gen.channel_names, z=None, env="inventory"), path)
    return path


def split_history(path: Path, exp: InventoryExperiment):
    """(known, held-out) halves of the CSV history, read as a user's file is read."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec

    hist = data.load(path, expected_channels=get_spec("inventory", **exp.env_kwargs).situation_names, env="inventory")
    half = hist.num_sequences // 2
    if half < 1:
        raise ValueError(f"{path}: needs at least 2 episodes (known history and held-out), has {hist.num_sequences}")
    known = data.SituationData(hist.sequences[:half], hist.channel_names, env="inventory")
    return known, hist.sequences[half:]


def write_offline(out: Path, exp: InventoryExperiment, known) -> Path:
    """COGOL's off-dynamics data: generated test-pattern sequences plus the known history."""
    from cogol_ros import data

    gen = data.generate("inventory", "test", exp.offline_per_z, seed=exp.history_seed + 1, **exp.env_kwargs)
    path = out / "offline_test_situations.npz"
    data.save_npz(data.concat([gen, known]), path)
    return path


def _metrics(ev) -> dict[str, Any]:
    from cogol_ros.learn.evaluate import bootstrap_ci

    return {"profit": float(ev.profit[0]), "profit_ci95": bootstrap_ci(ev.episode_profit[0]),
            "fill_rate": float(ev.fill_rate[0]), "kpis": ev.kpis[0]}


def evaluate_all(act_for, patterns: dict[str, np.ndarray], held_out: np.ndarray | None,
                 exp: InventoryExperiment, env_kwargs: dict | None = None) -> dict:
    """Profit and fill rate of one method per pattern, and on the held-out history (None: not); `act_for(n)`
    gives a fresh batched policy for n warehouses (a belief per warehouse, reset). `env_kwargs`: the env the
    method acts in (default the agents', exp.env_kwargs); demand and initial stock do not depend on it."""
    from cogol_ros.inventory import base_stock as bs

    kw = exp.env_kwargs if env_kwargs is None else env_kwargs
    rows = {k: _metrics(bs.evaluate_policy_inventory(act_for(exp.eval_episodes), z, num_episodes=exp.eval_episodes,
                                                     seed=exp.eval_seed, **kw))
            for k, z in patterns.items()}
    if held_out is not None:
        rows[HISTORY] = _metrics(bs.evaluate_on_history(act_for(len(held_out)), held_out, seed=exp.eval_seed, **kw))
    return rows


def residual_base(exp: InventoryExperiment) -> dict[str, float]:
    """The env_kwargs that make a `cover_factor` action a residual on the EWMA rule tuned on the training
    patterns (tuned exactly as `tune_rules` tunes it, so the table's ewma-order-up-to row is a = 0):
    forecast_alpha = its alpha, base_cover = its theta (L + 1)."""
    from cogol_ros.inventory import rules
    from cogol_ros.envs import get_spec

    kw = rule_env_kwargs(exp)
    spec = get_spec("inventory", **kw)
    paths = rules.demand_paths(spec.z_set("train"), exp.tuning_episodes, exp.eval_seed + 1, **kw)
    ewma = rules.tune("ewma-order-up-to", paths, kw, rules.RuleSearch(exp.tuning_grid_points, exp.tuning_rounds),
                      {"tuned_on": "train"})
    lead = int(exp.env_kwargs.get("lead_time", 2))
    return {"forecast_alpha": float(ewma.params["alpha"]), "base_cover": float(ewma.params["theta"]) * (lead + 1)}


def rule_env_kwargs(exp: InventoryExperiment) -> dict[str, Any]:
    """The env the classical rules act in: the agents' with the action in units (`order_up_to`). A rule's
    target is in units, and the profit does not depend on how the action is written (the same demand and
    initial stock), while a constant level in days of cover would meet the cover's cap on slow patterns."""
    from cogol_ros.envs.inventory import COVER_KWARGS

    return {**{k: v for k, v in exp.env_kwargs.items() if k not in COVER_KWARGS}, "action": "order_up_to"}


RULE_TUNING = ("tuning_episodes", "tuning_grid_points", "tuning_rounds", "eval_seed", "history_z",
               "history_episodes", "history_seed")
"""The protocol fields besides the rules' env that the tuned rules depend on (their demand paths and search)."""


def rule_set(protocol: dict[str, Any]) -> str:
    """The name of the folder of a protocol's tuned rules (`asdict` of an InventoryExperiment, or a result's
    `protocol` block), the same for every protocol whose rules are the same: the rules act in units whatever
    the agents' action, so protocols 2 to 5 share theirs. "1-sku", "3-skus", then any other scalar env kwarg
    (`lead_time=3`), then a digest of the rest (a cost config, a tuning set-up other than the default one)."""
    from cogol_ros.envs import get_spec
    from cogol_ros.envs.inventory import COVER_KWARGS

    defaults = asdict(InventoryExperiment())
    env = {k: v for k, v in (protocol.get("env_kwargs") or {}).items() if k not in COVER_KWARGS and k != "action"}
    skus = get_spec("inventory", **{k: v for k, v in env.items() if k != "config"}).action_dim
    named = {k: v for k, v in env.items() if k != "num_skus" and isinstance(v, (bool, int, float, str))}
    rest = {"env": {k: v for k, v in env.items() if k != "num_skus" and k not in named},
            **{k: protocol.get(k, defaults[k]) for k in RULE_TUNING
               if json.dumps(protocol.get(k, defaults[k])) != json.dumps(defaults[k])}}
    name = f"{skus}-sku{'s' if skus > 1 else ''}" + "".join(f"_{k}={v}" for k, v in sorted(named.items()))
    if rest["env"] or len(rest) > 1:
        name += "_" + hashlib.sha1(json.dumps(rest, sort_keys=True, default=str).encode()).hexdigest()[:8]
    return name


def rules_folder(result: dict[str, Any], result_path: str | Path) -> Path:
    """Where the rule files of a written inventory result lie: its `rules_dir` (relative to the result file), or,
    for a result written before results named it, the shared folder of `cogol reproduce`'s layout."""
    here = Path(result_path).parent
    if "rules_dir" in result:
        return Path(os.path.normpath(here / result["rules_dir"]))
    return here.parent / "rules" / rule_set(result["protocol"])


def decoder_check(policy_path: str, sequences: np.ndarray, num_skus: int = 1) -> dict[str, Any] | None:
    """How much of a test pattern the imagined next demand carries (`lab.checks.decoder_check` on the demand
    channels, z = the full-sequence belief): RMSE against the true next demand of the decoder's mean and
    of the last value (no model), the imagined spread against that error, and the imagined against the
    true demand steps. None for a policy without a VAE."""
    from lab.checks.decoder_check import decoder_check as check
    from cogol_ros.learn.policy import Policy

    vae = Policy.load(policy_path).vae
    if vae is None:
        return None
    r = check(vae, sequences, channels=range(num_skus))
    return {"demand_rmse_decoder": r["rmse_decoder_mean"], "demand_rmse_last_value": r["rmse_last_value"],
            "imagined_demand_std": r["imagined_std"], **r}


def tune_rules(exp: InventoryExperiment, known, rules_dir: Path) -> tuple[dict, dict]:
    """The classical rules: those a team deploys tuned on the training patterns (one rule each), the
    references tuned on each test pattern and on the known history (told its pattern, history_z, for
    the forecast rule). Returns ({name: rule}, {name: {pattern key: rule}}); every rule is saved in
    rules_dir."""
    from cogol_ros.inventory import rules
    from cogol_ros.envs import get_spec

    kw = rule_env_kwargs(exp)
    spec = get_spec("inventory", **kw)
    search = rules.RuleSearch(exp.tuning_grid_points, exp.tuning_rounds)
    seed = exp.eval_seed + 1
    rules_dir.mkdir(parents=True, exist_ok=True)
    train_paths = rules.demand_paths(spec.z_set("train"), exp.tuning_episodes, seed, **kw)
    deployable = {}
    for name in rules.DEPLOYABLE:
        deployable[name] = rules.tune(name, train_paths, kw, search, {"tuned_on": "train"})
        rules.save_rule(deployable[name], rules_dir / f"{name}.json")
    hist = rules.history_paths(known.sequences, seed, **kw)
    pattern_paths = {z_key(z): rules.demand_paths(z, exp.tuning_episodes, seed, **kw)
                     for z in spec.z_set("test")}
    pattern_paths[HISTORY] = rules.DemandPaths(hist.sequences, hist.initial_states,
                                               np.repeat(np.array([exp.history_z]), len(hist.sequences), 0))
    references: dict[str, dict] = {}
    for name in rules.REFERENCES:
        references[name] = {}
        for key, paths in pattern_paths.items():
            rule = rules.tune(name, paths, kw, search, {"tuned_on": key})
            references[name][key] = rule
            rules.save_rule(rule, rules_dir / f"{name}_{key.replace(',', '_')}.json")
    return deployable, references


def rule_rows(exp: InventoryExperiment, rules_dir: Path, known, held_out) -> tuple[dict, dict]:
    """Tune every rule (`tune_rules`) and evaluate it: the deployable ones on every pattern and the
    held-out history, each reference on the pattern it was tuned for. Returns (table rows, parameters)."""
    from cogol_ros.envs import get_spec

    spec = get_spec("inventory", **exp.env_kwargs)
    train = {z_key(z): z for z in spec.z_set("train")}
    test = {z_key(z): z for z in spec.z_set("test")}
    deployable, references = tune_rules(exp, known, rules_dir)
    kw = rule_env_kwargs(exp)
    methods: dict[str, Any] = {name: evaluate_all(rule.with_streams, {**train, **test}, held_out, exp, kw)
                               for name, rule in deployable.items()}
    for name, per_pattern in references.items():
        rows = {k: evaluate_all(per_pattern[k].with_streams, {k: z}, None, exp, kw)[k] for k, z in test.items()}
        rows[HISTORY] = evaluate_all(per_pattern[HISTORY].with_streams, {}, held_out, exp, kw)[HISTORY]
        methods[name] = rows
    params = {name: rule.params for name, rule in deployable.items()}
    params.update({name: {k: r.params for k, r in per.items()} for name, per in references.items()})
    return methods, params


def pooled_over(methods: dict, keys: list[str]) -> dict[str, dict[str, float]]:
    """Mean profit and fill rate of each method over the patterns `keys`."""
    return {m: {"profit": float(np.mean([rows[k]["profit"] for k in keys])),
                "fill_rate": float(np.mean([rows[k]["fill_rate"] for k in keys]))}
            for m, rows in methods.items() if all(k in rows for k in keys)}


def sample_action(actor, x: np.ndarray, generator: np.random.Generator) -> np.ndarray:
    """SAC's stochastic action clip(center + half tanh(mean + std eps)) in env units, from the modules of a
    policy file's deterministic actor (the same networks `Policy` runs), eps drawn as `SAC.act` draws it
    from a numpy generator: (n, input dim) -> (n, action_dim)."""
    import torch

    with torch.inference_mode():
        mean, log_std = actor.actor(actor.normalizer(torch.as_tensor(np.asarray(x), dtype=torch.float32)))
        eps = torch.from_numpy(generator.standard_normal(mean.shape, dtype=np.float32))
        u = torch.addcmul(mean, log_std.exp(), eps)
        a = torch.clamp(torch.addcmul(actor.a_center, torch.tanh(u), actor.a_half), actor.a_low, actor.a_high)
    return a.numpy()


def _policy_act(path: str, stochastic: bool = False, seed: int = 0):
    """`act_for(n)` of a policy file: its deterministic action (the protocol's), or SAC's stochastic one."""
    from cogol_ros.learn.policy import Policy

    def act_for(n: int):
        p = Policy.load(path, num_streams=n)
        if not stochastic:
            return lambda s, c: p.step(s, c)
        gen = np.random.default_rng(seed)

        def act(s, c):
            parts = {"state": s, "situation": c}
            if p.uses_belief:
                parts["belief"] = p.update_belief(c)
            return sample_action(p.actor, p.input.assemble(parts), gen)
        return act
    return act_for


def run_inventory(out_dir: str | Path, exp: InventoryExperiment | None = None,
                  rules_dir: str | Path | None = None) -> dict[str, Any]:
    """Train the agents, tune the classical rules, evaluate all; write inventory.json and .png into out_dir, the
    rule files into rules_dir (None: out_dir/rules; `cogol reproduce`: the rule set's shared folder)."""
    from cogol_ros import data
    from cogol_ros.envs import get_spec
    from cogol_ros.learn.evaluate import bootstrap_ci

    exp = exp or versioned(InventoryExperiment)
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    rules_dir = Path(rules_dir).resolve() if rules_dir else out / "rules"
    t0 = time.perf_counter()
    if exp.env_kwargs.get("action") == "cover_factor" and "base_cover" not in exp.env_kwargs:
        exp.env_kwargs.update(residual_base(exp))  # before anything reads the env set-up (runs, rules)
    csv_path = write_history(out, exp)
    known, held_out = split_history(csv_path, exp)
    exp.cogol_offline = str(write_offline(out, exp, known))
    tuned_exp, tuned = tuned_protocol(exp, out)  # the fair tuning stage, where the protocol has one
    runs = train_runs(tuned_exp, out)

    spec = get_spec("inventory", **exp.env_kwargs)
    train = {z_key(z): z for z in spec.z_set("train")}
    test = {z_key(z): z for z in spec.z_set("test")}
    patterns = {**train, **test}
    methods, rule_params = rule_rows(exp, rules_dir, known, held_out)
    per_run = [{"algo": r["algo"], "seed": r["seed"], "train_seconds": r["train_seconds"],
                "trained_now": r["trained_now"],
                "rows": evaluate_all(_policy_act(r["policy"]), patterns, held_out, exp),
                "rows_stochastic": evaluate_all(_policy_act(r["policy"], True, exp.eval_seed), patterns, held_out, exp)}
               for r in runs]
    check_seqs = data.generate("inventory", "test", 8, seed=exp.eval_seed + 2, **exp.env_kwargs).sequences
    for r, row in zip(runs, per_run):
        row["decoder_check"] = decoder_check(r["policy"], check_seqs, spec.action_dim)
    for algo in exp.algos:
        mine = [r["rows"] for r in per_run if r["algo"] == algo]
        methods[algo] = {k: {"profit": float(np.mean([m[k]["profit"] for m in mine])),
                             "profit_ci95": bootstrap_ci(np.array([m[k]["profit"] for m in mine])),
                             "fill_rate": float(np.mean([m[k]["fill_rate"] for m in mine])),
                             "seeds": [m[k]["profit"] for m in mine]} for k in mine[0]}
    test_keys = [*test, HISTORY]
    pooled = {m: float(np.mean([rows[k]["profit"] for k in test_keys])) for m, rows in methods.items()}
    stochastic = {algo: {mode: float(np.mean([np.mean([r[rows][k]["profit"] for k in test_keys])
                                              for r in per_run if r["algo"] == algo]))
                         for mode, rows in (("deterministic", "rows"), ("stochastic", "rows_stochastic"))}
                  for algo in exp.algos}
    summary = inventory_summary(methods, per_run, test_keys, exp.algos)
    if exp.claims:  # a confirmatory protocol: its claims on profits per seed, the rules as fixed references
        from cogol_ros.analysis.stats import confirmatory_summary

        view = {"runs": [{"algo": r["algo"], "seed": r["seed"], "per_z": {k: v["profit"] for k, v in r["rows"].items()}}
                         for r in per_run],
                "train_z": list(train), "test_z": test_keys,
                "reference": {m: {k: v["profit"] for k, v in rows.items()} for m, rows in methods.items()
                              if m not in exp.algos}}
        summary["confirmatory"] = confirmatory_summary(view, exp.version, exp.claims)
    result = {"experiment": "inventory", "protocol": asdict(exp), "summary": summary, "train_patterns": list(train),
              "test_patterns": test_keys, "history_csv": csv_path.name, "rules": rule_params,
              "rules_dir": os.path.relpath(rules_dir, out),
              "table": methods, "test_pooled_profit": pooled, "test_pooled": pooled_over(methods, test_keys),
              "env_test_pooled": pooled_over(methods, list(test)), "runs": per_run,
              "evaluation": {"used": exp.learning.evaluation, "test_pooled_profit_by_mode": stochastic},
              **timing(runs, time.perf_counter() - t0), "machine": {"cpus": os.cpu_count()}}
    if tuned is not None:
        result["tuning"] = tuned
    if exp.kl_choice is not None:
        result["kl_weight_chosen"] = tuned_exp.kl_weight
    write_result(out, result, lambda path: plot_inventory(result, known.sequences, path))
    return result


PAIRS = (("cogol", "situational"), ("cogol", "cogol-no-offdyn"))


def inventory_summary(methods: dict, per_run: list[dict], test_keys: list[str], algos) -> dict[str, Any]:
    """The result's `summary`: seeds, pooled test profit per method, per-seed paired differences of the
    agents (pooled over the test patterns and per pattern), fill rate per method and pattern, and the
    issue's aims evaluated (COGOL >= the EWMA rule, >= 95% of the rule told z, above situational)."""
    from cogol_ros.analysis.stats import paired_difference

    def seeds_of(algo):
        rows = sorted((r for r in per_run if r["algo"] == algo), key=lambda r: r["seed"])
        return [r["seed"] for r in rows], rows

    pooled = {m: float(np.mean([rows[k]["profit"] for k in test_keys]))
              for m, rows in methods.items() if all(k in rows for k in test_keys)}
    paired: dict[str, Any] = {}
    for a, b in PAIRS:
        if a not in algos or b not in algos:
            continue
        (sa, ra), (sb, rb) = seeds_of(a), seeds_of(b)
        if sa != sb or len(sa) < 2:
            continue
        va = np.array([[r["rows"][k]["profit"] for k in test_keys] for r in ra])
        vb = np.array([[r["rows"][k]["profit"] for k in test_keys] for r in rb])
        paired[f"{a}-{b}"] = {**paired_difference(va.mean(1), vb.mean(1)),
                              "per_pattern": {k: paired_difference(va[:, i], vb[:, i]) for i, k in enumerate(test_keys)}}
    seeds = min((len(seeds_of(a)[0]) for a in algos), default=0)
    out = {"seeds": seeds, "pooled_test_profit": pooled, "paired": paired,
           "fill_rate": {m: {k: rows[k]["fill_rate"] for k in test_keys if k in rows} for m, rows in methods.items()}}
    if "cogol" in pooled:
        aims = {}
        if "ewma-order-up-to" in pooled:
            aims["cogol_at_or_above_ewma"] = pooled["cogol"] >= pooled["ewma-order-up-to"]
        if "forecast-told-z" in pooled:
            aims["cogol_share_of_told_z"] = pooled["cogol"] / pooled["forecast-told-z"]
            aims["cogol_at_least_95pct_of_told_z"] = aims["cogol_share_of_told_z"] >= 0.95
        if "cogol-situational" in paired:
            aims["cogol_above_situational"] = paired["cogol-situational"]["holds"] == "above"
        out["aims"] = aims
    return out


def plot_inventory(result: dict[str, Any], history: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = result["test_patterns"]
    from cogol_ros.inventory.rules import DEPLOYABLE, REFERENCES

    methods = [m for m in (*DEPLOYABLE, *REFERENCES, *result["protocol"]["algos"]) if m in result["table"]]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), gridspec_kw={"width_ratios": [2, 2, 1.3]})
    width = 0.8 / len(methods)
    x = np.arange(len(keys))
    for i, m in enumerate(methods):
        rows = result["table"][m]
        profit = np.array([rows[k]["profit"] for k in keys])
        ci = np.array([rows[k]["profit_ci95"] for k in keys])
        off = (i - (len(methods) - 1) / 2) * width
        axes[0].bar(x + off, profit, width, yerr=np.abs(ci.T - profit), capsize=2, label=m)
        axes[1].bar(x + off, [rows[k]["fill_rate"] for k in keys], width, label=m)
    labels = [k.replace(",", "\n") if k != HISTORY else "CSV\nhistory" for k in keys]
    for ax, title in ((axes[0], "profit per 100-day episode (95% CI)"), (axes[1], "fill rate")):
        ax.set_xticks(x, labels, fontsize=6)
        ax.set_title(title)
    axes[1].set_ylim(0, 1.05)
    handles, names = axes[0].get_legend_handles_labels()  # below the panels: inside, it hid the tallest bars
    fig.legend(handles, names, loc="lower center", ncol=len(methods), fontsize=7, frameon=False)
    for seq in history[:4]:
        axes[2].plot(seq[:, 0], lw=0.8)
    axes[2].set(title=f"CSV demand history ({min(len(history), 4)} known windows)", xlabel="day", ylabel="units")
    fig.suptitle("Inventory: test patterns (level, amplitude, period, rho, noise) and the CSV warehouse")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)
