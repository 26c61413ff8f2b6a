"""Why the rollout learner (`lab.rollout_pi`) does not work yet: two checks on the training distribution,
with no benchmark instance involved.

  clone   the order network trained on the teacher's own orders (clean labels, no rollouts): its accuracy on
          those states and its cost per period when it acts, against the teacher's on the same problems
  clone-level  the same with a structured head: the network gives the teacher's order-up-to level and cap (its two
          parameters, regression) and the order is clip(level - position, 0, cap), so it need not learn the
          arithmetic on the stock
  belief  how much of the demand mean (the cycle's average) the belief tells, against the mean sales so far:
          R^2 of a least-squares fit of it on each input, fitted on half the teacher's states, scored on the other
  belief-kl  the same for beliefs trained with other settings (`SETTINGS`: KL weight, reconstruction steps, VAE
          updates; the shipped one is KL 1, one step, 1500): the belief above has collapsed to the prior, and
          this choice is made on the training distribution only; each setting is saved
          as it finishes and a rerun trains only the missing ones
  belief-traces  the belief that "belief-kl" finds best (`chosen_setting`) over t, per latent, on the instances'
          two demand processes and six training problems (belief_traces.png)
  labels  two iterations with soft and with argmin labels (`RolloutPIConfig.labels`): iteration 1's cost per
          period (the network trained on iteration 0's labels, acting) against the teacher's at iteration 0

    PYTHONPATH=. .venv/bin/python lab/scripts/rollout_check.py [--checks clone,clone-level,belief,labels] [--out lab/results/lost-sales-learned/rollout-check]

Writes rollout_check.json (one entry per check run; a check already in the file is kept, not rerun).
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch

from cogol_ros.envs.lost_sales import capped_base_stock
from cogol_ros.learn.censored_belief import CensoredBeliefConfig
from cogol_ros.learn.censored_belief import belief as _belief
from lab.rollout_pi import NetPolicy, OrderNet, RolloutPIConfig, Teacher, collect, features, fit, train_rollout_pi


def belief(cfg: RolloutPIConfig, path):
    """The censored-sales belief a rollout run of `cfg` streams."""
    return _belief(CensoredBeliefConfig.of(cfg), path)

CLONE = {"states_per_iteration": 6400, "envs": 128, "iterations": 1}
LABELS = {"states_per_iteration": 3200, "envs": 128, "iterations": 2}


def clone_check(belief_path: Path, fields: dict | None = None) -> dict:
    """`fields`: RolloutPIConfig fields (default CLONE; a test gives a tiny set)."""
    fields = CLONE if fields is None else fields
    cfg = RolloutPIConfig(**fields)
    vae = belief(cfg, belief_path)
    teacher = Teacher(cfg.teacher_cap_sd)
    snaps = collect(teacher, cfg, vae, np.random.default_rng(0))
    x, y = features(snaps.state(), snaps.c, snaps.belief), np.minimum(teacher.orders(snaps), cfg.max_order)
    target = np.zeros((len(y), cfg.max_order + 1), dtype=np.float32)
    target[np.arange(len(y)), y] = 1.0
    net = OrderNet(x.shape[1], cfg.max_order, cfg.hidden)
    loss = fit(net, x, target, cfg, torch.Generator().manual_seed(0))
    with torch.inference_mode():
        pred = net(torch.from_numpy(x)).argmax(-1).numpy()
    net_run = collect(NetPolicy(net, cfg.max_order), cfg, vae, np.random.default_rng(1))
    teacher_run = collect(teacher, cfg, vae, np.random.default_rng(1))
    onhand = net_run.plant.onhand
    return {"config": fields, "teacher_cost_per_period": teacher_run.collect_cost,
            "clone_cost_per_period": net_run.collect_cost, "clone_loss": loss,
            "train_accuracy": float((pred == y).mean()), "train_mean_abs_error": float(np.abs(pred - y).mean()),
            "teacher_mean_order": float(y.mean()),
            "clone_states_max_onhand": float(np.max(onhand)),
            "teacher_states_max_onhand": float(np.max(snaps.plant.onhand))}


class LevelPolicy:
    """Capped base-stock with a network's level and cap per state (from `features`)."""

    def __init__(self, net: torch.nn.Module, scale: float, skip: int, mean_sales: bool = False):
        self.net, self.scale, self.skip, self.mean_sales = net, scale, skip, mean_sales

    @torch.inference_mode()
    def parameters(self, st) -> tuple[np.ndarray, np.ndarray]:
        out = self.net(torch.from_numpy(level_inputs(st, self.skip, self.mean_sales))).numpy() * self.scale
        return np.maximum(np.rint(out[:, 0]), 0), np.maximum(np.rint(out[:, 1]), 0)

    def orders(self, st) -> np.ndarray:
        level, cap = self.parameters(st)
        return capped_base_stock(level, st.plant.position, cap).astype(np.int64)


def level_inputs(st, skip: int, mean_sales: bool) -> np.ndarray:
    """`features` without its first `skip` columns, and with the mean sales per period so far (/20) when asked."""
    x = features(st.state(), st.c, st.belief)[:, skip:]
    if mean_sales:
        x = np.column_stack([x, st.sales_sum / np.maximum(st.t, 1) / 20.0])
    return np.ascontiguousarray(x, dtype=np.float32)


def clone_level_check(belief_path: Path, fields: dict | None = None, scale: float = 100.0) -> dict:
    """The structured head cloned by regression (MSE on level and cap / `scale`, Adam, the learner's epochs and
    batch): once on all of `features`; once without the stock columns (on hand, pipeline, position: the
    teacher's level and cap do not depend on them, and a network that sees them can extrapolate from a stock it
    never saw); once without them but with the mean sales per period so far (a plain statistic of the censored
    history)."""
    fields = CLONE if fields is None else fields
    cfg = RolloutPIConfig(**fields)
    vae = belief(cfg, belief_path)
    teacher = Teacher(cfg.teacher_cap_sd)
    snaps = collect(teacher, cfg, vae, np.random.default_rng(0))
    level, cap = teacher.parameters(snaps)
    np.testing.assert_array_equal(capped_base_stock(level, snaps.plant.position, cap), teacher.orders(snaps))
    stock_columns = cfg.max_lead_time + 1  # the plant's max_lead_time stock columns, then the position (`features`)
    out = {"config": fields}
    for name, skip, mean_sales in (("all_features", 0, False), ("without_stock", stock_columns, False),
                                   ("without_stock_with_mean_sales", stock_columns, True)):
        out[name] = _clone_level(cfg, vae, teacher, snaps, level, cap, scale, skip, mean_sales)
    return out


def _clone_level(cfg, vae, teacher, snaps, level, cap, scale: float, skip: int, mean_sales: bool) -> dict:
    x = torch.from_numpy(level_inputs(snaps, skip, mean_sales))
    y = torch.from_numpy(np.column_stack([level, cap]).astype(np.float32) / scale)
    torch.manual_seed(0)
    layers, d = [], x.shape[1]
    for h in cfg.hidden:
        layers += [torch.nn.Linear(d, h), torch.nn.ReLU()]
        d = h
    net = torch.nn.Sequential(*layers, torch.nn.Linear(d, 2))
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(0)
    for _ in range(cfg.epochs):
        perm = torch.randperm(len(x), generator=gen)
        for i in range(0, len(x), cfg.batch_size):
            idx = perm[i:i + cfg.batch_size]
            loss = torch.nn.functional.mse_loss(net(x[idx]), y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    policy = LevelPolicy(net, scale, skip, mean_sales)
    got_level, got_cap = policy.parameters(snaps)
    net_run = collect(policy, cfg, vae, np.random.default_rng(1))
    teacher_run = collect(teacher, cfg, vae, np.random.default_rng(1))
    return {"teacher_cost_per_period": teacher_run.collect_cost, "clone_cost_per_period": net_run.collect_cost,
            "train_accuracy": float((policy.orders(snaps) == teacher.orders(snaps)).mean()),
            "level_mean_abs_error": float(np.abs(got_level - level).mean()),
            "cap_mean_abs_error": float(np.abs(got_cap - cap).mean()),
            "clone_states_max_onhand": float(np.max(net_run.plant.onhand))}


def _r2(x: np.ndarray, y: np.ndarray, train: np.ndarray) -> float:
    """Held-out R^2 of y on [1, x], least squares on the `train` rows."""
    a = np.column_stack([np.ones(len(x)), x])
    coef = np.linalg.lstsq(a[train], y[train], rcond=None)[0]
    test = ~train
    resid = y[test] - a[test] @ coef
    return float(1.0 - resid.var() / y[test].var())


def _quadratic(x: np.ndarray) -> np.ndarray:
    """x with every product x_i x_j (i <= j): a least-squares fit on it finds a belief's curved map to a target."""
    i, j = np.triu_indices(x.shape[1])
    return np.column_stack([x, x[:, i] * x[:, j]])


def _targets(z: np.ndarray) -> dict[str, np.ndarray]:
    """What a belief over a problem's demand could tell, from its z (`lost_sales_env.Z_NAMES`): the demand mean (the
    cycle's average), its log, the log index of dispersion log(var / mean) of one period's demand at that mean
    (Poisson 0, geometric log(1 + m), negative binomial log(1 + m / size): the family), and whether it is cyclic."""
    from cogol_ros.envs.demand_families import FAMILIES

    cycle = z[:, 2].astype(np.int64)
    valid = np.arange(z.shape[1] - 3)[None, :] < cycle[:, None]
    m = np.where(valid, z[:, 3:], 0.0).sum(-1) / cycle
    fam = z[:, 0].astype(np.int64)
    extra = np.select([fam == FAMILIES.index("geometric"), fam == FAMILIES.index("negative_binomial")],
                      [m, m / np.maximum(z[:, 1], 1e-9)], 0.0)
    return {"demand_mean": m, "log_demand_mean": np.log(m), "log_dispersion": np.log1p(extra),
            "cyclic": (cycle > 1).astype(np.float64)}


def belief_check(belief_path: Path, fields: dict | None = None) -> dict:
    """R^2 of the demand mean on the belief (mean, variance), on the mean sales so far, and on both; R^2 on the
    belief of the other `_targets` (log mean, log dispersion, cyclic); and per latent the mean |belief mean| and the
    mean posterior variance (the prior's: 0 and 1; near them, the belief has collapsed to the prior). Every R^2 is
    fitted on half the teacher's states and scored on the other half."""
    fields = CLONE if fields is None else fields
    cfg = RolloutPIConfig(**fields)
    vae = belief(cfg, belief_path)
    snaps = collect(Teacher(cfg.teacher_cap_sd), cfg, vae, np.random.default_rng(2))
    targets = _targets(snaps.z)
    m = targets["demand_mean"]
    sales = snaps.sales_sum / np.maximum(snaps.t, 1)
    train = np.random.default_rng(3).random(len(m)) < 0.5
    inputs = {"belief": snaps.belief, "mean_sales": sales[:, None],
              "belief_and_mean_sales": np.column_stack([snaps.belief, sales])}
    d = snaps.belief.shape[1] // 2
    late = snaps.t >= 100
    return {"config": fields, "states": int(len(m)), "demand_mean_range": [float(m.min()), float(m.max())],
            "r2": {k: _r2(v, m, train) for k, v in inputs.items()},
            "r2_belief": {k: _r2(snaps.belief, v, train) for k, v in targets.items() if k != "demand_mean"},
            "r2_belief_quadratic": {k: _r2(_quadratic(snaps.belief), v, train) for k, v in targets.items()},
            "r2_belief_after_100_periods": ({k: _r2(snaps.belief[late], v[late], train[late])
                                             for k, v in targets.items()} if late.sum() >= 20 else None),
            "belief_mean_abs": np.abs(snaps.belief[:, :d]).mean(0).tolist(),
            "posterior_variance": snaps.belief[:, d:].mean(0).tolist()}


SETTINGS = ((0.3, 1, 1500), (0.1, 1, 1500), (0.03, 1, 1500), (1.0, 32, 1500), (0.002, 1, 1500), (0.002, 32, 1500),
            (0.01, 1, 1500, 4), (0.01, 1, 1500, 8), (0.01, 1, 1500, 2, (2, 3)), (0.01, 1, 1500, 8, (2, 3)))
"""(KL weight, reconstruction steps, VAE updates[, latent dimensions[, decoder channels]]) per setting of check
"belief-kl"; the shipped belief is (1, 1, 1500, 2, all channels). 0.002 is the sequence ELBO's per-step weight
(1 / 499 transitions of the 500-period sequences); 32 steps per sequence is part of the cheetah remedy
(docs/results/cheetah.md section 3; its 4x the updates was not run here); 4 and 8 latents give room beside a cycle's phase
means, which the first settings' two latents also carry. Decoder channels (2, 3): the decoder reads the cycle
position of c_t-1 but not its sales and stock-out flag (`VAEConfig.decoder_channels`), so the level of demand has
to come from the belief. All on the training distribution."""
MEASURES = ("r2", "r2_belief", "r2_belief_quadratic", "r2_belief_after_100_periods", "belief_mean_abs",
            "posterior_variance")
"""What "belief-kl" keeps per setting; a kept setting without one of them is measured again from its saved belief."""


def setting_name(kl: float, steps: int, updates: int, latents: int = 2, channels: tuple | None = None) -> str:
    """A setting's key in the result (and its belief file's stem): the KL weight alone for the early ones."""
    if (steps, updates, latents, channels) == (1, 1500, 2, None):
        return f"{kl:g}"
    return (f"kl{kl:g}_steps{steps}_updates{updates}" + ("" if latents == 2 else f"_latent{latents}")
            + ("" if channels is None else "_reads" + "-".join(map(str, channels))))


def setting_fields(fields: dict, setting: tuple) -> dict:
    """RolloutPIConfig fields of a belief trained with `setting` (KL weight, steps, updates[, latents[, decoder
    channels]]) over `fields`."""
    kl, steps, updates, *more = setting
    vae_cfg = {**RolloutPIConfig().vae, **fields.get("vae", {}), "kl_weight": float(kl)}
    if steps != 1:
        vae_cfg["reconstruction_steps"] = int(steps)
    if more:
        vae_cfg["latent_dim"] = int(more[0])
    if len(more) > 1:
        vae_cfg["decoder_channels"] = [int(i) for i in more[1]]
    return {**fields, "vae": vae_cfg, "vae_steps": int(updates)}


def setting_path(belief_path: Path, key: str) -> Path:
    """Where the belief of setting `key` is saved: beside the default one."""
    return belief_path.parent / f"belief_{key if '_' in key else 'kl' + key}.safetensors"


def belief_kl_check(belief_path: Path, fields: dict | None = None, settings=SETTINGS, done: dict | None = None) -> dict:
    """`belief_check` for a belief trained (and saved beside `belief_path`) with each setting (KL weight,
    reconstruction steps, VAE updates[, latents[, decoder channels]]); settings already in `done` (an earlier result
    of this check) with every one of `MEASURES` are kept."""
    fields = CLONE if fields is None else fields
    out = {"config": fields, **{k: v for k, v in (done or {}).items() if k != "config"}}
    for setting in settings:
        key = setting_name(*setting)
        if isinstance(out.get(key), dict) and set(MEASURES) <= set(out[key]):
            continue
        r = belief_check(setting_path(belief_path, key), setting_fields(fields, setting))
        out[key] = {k: r[k] for k in MEASURES}
    return out


def chosen_setting(kl_result: dict) -> str:
    """The setting of a "belief-kl" result whose belief best tells the demand mean: the largest held-out R^2 of
    the log demand mean on the belief's quadratic features (the training distribution only; ties: the first)."""
    rows = {k: v for k, v in kl_result.items() if isinstance(v, dict) and "r2_belief_quadratic" in v}
    if not rows:
        raise ValueError("belief-kl has no measured setting yet")
    return max(rows, key=lambda k: rows[k]["r2_belief_quadratic"]["log_demand_mean"])


TRACE_TRAIN = 6
"""Training problems (stationary draws of the distribution) beside the two test processes in "belief-traces"."""


def belief_traces_check(belief_path: Path, fields: dict | None = None, kl_result: dict | None = None,
                        per_z: int = 32, length: int = 500) -> dict:
    """The chosen belief (`chosen_setting` of `kl_result`) per pattern over t: `lab.checks.belief_separation`'s traces
    of `per_z` recorded censored-sales sequences (the base-stock recorder, L, p drawn from the distribution) of
    the instances' two demand processes (Poisson 10, geometric 10: situations only, as the paper allows) and of
    `TRACE_TRAIN` stationary training problems; separation between them per latent."""
    from lab.checks.belief_separation import belief_traces, separation
    from cogol_ros.envs.demand_families import FAMILIES
    from cogol_ros.envs.lost_sales_env import Z_TEST, CycleSituation
    from cogol_ros.envs.lost_sales_problems import ProblemDistribution

    fields = CLONE if fields is None else fields
    key = chosen_setting(kl_result)
    settings = {setting_name(*st): st for st in SETTINGS}
    if key not in settings:
        raise ValueError(f"belief-kl's best setting {key!r} is not one of SETTINGS")
    cfg = RolloutPIConfig(**setting_fields(fields, settings[key]))
    vae = belief(cfg, setting_path(belief_path, key))
    problems = ProblemDistribution.of(cfg.problems)
    rng = np.random.default_rng(5)
    drawn = problems.sample(64 * TRACE_TRAIN, rng)["z"]
    train_z = drawn[drawn[:, 2] == 1][:TRACE_TRAIN]
    process = CycleSituation("censored", "base_stock", problems=problems, max_lead_time=cfg.max_lead_time)
    traces, splits = {}, {}
    for split, zs in (("train", train_z), ("test", np.asarray(Z_TEST))):
        for z in zs:
            family = FAMILIES[int(z[0])]
            name = f"{family} mean {z[3]:.3g}" + (f" size {z[1]:.3g}" if family == "negative_binomial" else "")
            seqs = process.sample(np.repeat(z[None], per_z, 0), length, rng)
            traces[name], splits[name] = belief_traces(vae, seqs), split
    return {"setting": key, "per_z": per_z, "length": length, "splits": splits,
            "separation": separation(traces, splits),
            "traces": {k: {n: v.tolist() for n, v in tr.items() if n != "final_means"} for k, tr in traces.items()}}


def labels_check(belief_path: Path, fields: dict | None = None) -> dict:
    """`fields`: RolloutPIConfig fields (default LABELS, two iterations)."""
    fields = LABELS if fields is None else fields
    out = {}
    for kind in ("soft", "argmin"):
        with tempfile.TemporaryDirectory() as tmp:
            shutil.copy(belief_path, Path(tmp) / "belief.safetensors")
            cfg = RolloutPIConfig(**{**fields, "labels": kind})
            train_rollout_pi(cfg, tmp, progress=False)
            hist = json.loads((Path(tmp) / "train.json").read_text())["history"]
        it = {h["iteration"]: h for h in hist if h["iteration"] >= 0}
        out[kind] = {"teacher_cost_per_period": it[0]["collect_cost_per_period"],
                     "iteration1_cost_per_period": it[1]["collect_cost_per_period"],
                     "loss": [it[0]["loss"], it[1]["loss"]]}
    return {"config": fields, **out}


def belief_table(result: dict) -> str:
    """Markdown of "belief-kl" (docs/results.md): per setting the held-out R^2 on the belief (linear and quadratic)
    of the demand mean, the log dispersion index and whether demand is cyclic, against the mean sales so far,
    and the mean posterior variance over the latents."""
    rows = ["| KL weight | reconstruction steps | VAE updates | latents | decoder reads | R^2 demand mean: belief "
            "(quadratic) | R^2 mean sales so far | R^2 both | R^2 log dispersion (quadratic) | R^2 cyclic | posterior "
            "variance |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    kl = result.get("belief-kl", {})
    shipped = result.get("belief")
    if shipped:  # check "belief": the shipped belief, measured before the quadratic fit existed
        rows.append(f"| 1 | 1 | 1500 | 2 | all of c | {shipped['r2']['belief']:.3f} | {shipped['r2']['mean_sales']:.2f} | "
                    f"{shipped['r2']['belief_and_mean_sales']:.2f} | - | - | {np.mean(shipped['posterior_variance']):.2f} |")
    for setting in SETTINGS:
        v = kl.get(setting_name(*setting))
        if not isinstance(v, dict):
            continue
        k, steps, updates, *more = setting
        reads = "all of c" if len(more) < 2 else "cycle position only"
        q = v["r2_belief_quadratic"]
        rows.append(f"| {k:g} | {steps} | {updates} | {more[0] if more else 2} | {reads} | {v['r2']['belief']:.2f} "
                    f"({q['demand_mean']:.2f}) | {v['r2']['mean_sales']:.2f} | {v['r2']['belief_and_mean_sales']:.2f} | "
                    f"{v['r2_belief']['log_dispersion']:.2f} ({q['log_dispersion']:.2f}) | {q['cyclic']:.2f} | "
                    f"{np.mean(v['posterior_variance']):.2f} |")
    tr = result.get("belief-traces")
    if tr:
        sep = tr["separation"]
        rows.append(f"\nbelief-traces ({tr['setting']}): between/within per latent, training problems "
                    f"{', '.join(f'{x:.2g}' for x in sep['between_over_within_train'])}; the two test processes "
                    f"{', '.join(f'{x:.2g}' for x in sep['between_over_within_test'])}; final variance "
                    f"{np.mean(sep['final_variance']['train']):.2f} (train), {np.mean(sep['final_variance']['test']):.2f} (test)")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checks", default="clone,clone-level,belief,labels")
    ap.add_argument("--out", default="lab/results/lost-sales-learned/rollout-check")
    ap.add_argument("--belief", default="lab/results/lost-sales-learned/lyu16-learned/runs/rollout-pi/seed0/"
                                        "belief.safetensors",
                    help="a trained belief of the default distribution (trained and saved there when missing)")
    ap.add_argument("--tables", action="store_true", help="only print the belief tables of the result")
    a = ap.parse_args()
    out = Path(a.out)
    if a.tables:
        print(belief_table(json.loads((out / "rollout_check.json").read_text())))
        return
    out.mkdir(parents=True, exist_ok=True)
    path = out / "rollout_check.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    checks = {"clone": clone_check, "clone-level": clone_level_check, "belief": belief_check,
              "belief-kl": belief_kl_check, "belief-traces": belief_traces_check, "labels": labels_check}
    for name in [c.strip() for c in a.checks.split(",") if c.strip()]:
        if name not in checks:
            ap.error(f"--checks: {name!r} is none of {', '.join(checks)}")
        if name == "belief-traces":  # the chosen belief's traces, with their figure
            if result.get(name, {}).get("setting") != chosen_setting(result.get("belief-kl") or {}):
                result[name] = belief_traces_check(Path(a.belief), kl_result=result.get("belief-kl") or {})
                path.write_text(json.dumps(result, separators=(",", ":")))
            from lab.checks.belief_separation import plot_belief_separation

            plot_belief_separation(result[name], out / "belief_traces.png",
                                   title=f"lost sales, censored sales: the belief {result[name]['setting']} per latent")
        elif name == "belief-kl":  # one setting at a time, saved as each finishes
            for setting in SETTINGS:
                result[name] = belief_kl_check(Path(a.belief), settings=(setting,), done=result.get(name))
                path.write_text(json.dumps(result, separators=(",", ":")))
        elif name not in result:
            result[name] = checks[name](Path(a.belief))
            path.write_text(json.dumps(result, separators=(",", ":")))
        shown = {k: v for k, v in result[name].items() if k != "traces"}
        print(name, json.dumps(shown), flush=True)


if __name__ == "__main__":
    main()
