"""COGOL's cost per environment step against plain SAC when a protocol's seeds train as one model.

`bench_cogol.py` times solo runs. The reproduce protocols train an algorithm's seeds together (one
`Trainer` of S seeds: one `SAC` with a seed axis, and for the belief variants one `VAETrainer` of the S
VAEs), which makes the SAC part cheaper per seed and so raises the share of everything else. This bench
builds one `Trainer` of `--seeds` seeds per algorithm (situational, cogol-no-offdyn, cogol) on the reproduce protocol's training
config (`--protocol`, default tracking's latest), shortened to one warm-up round and
`--rounds` learning rounds, and steps them one episode round each in turn (who goes first rotates), so
load from other processes hits them alike. Per env step of one seed: wall time, its ratio to situational
(the issue's target: <= 1.3), and where it goes (the batched SAC update and act, the batched VAE update,
belief streaming, relabelling, test-sequence beliefs, the rest of the loop). The VAE pretraining is a
one-off, reported apart with its time per update.

Two ratios of the VAE update itself, measured in this process on the protocol's VAE config and pools:
the update of all seeds in one `VAETrainer` against the same seeds' one-VAE trainers one after another
(what seed batching adds), and the encoder pass the loss needs (`seed_gru.gru_at_steps`, each sequence run
to its belief step) against `nn.GRU` run over the whole sequences (what the trainer did before) and against
`nn.GRU` on packed sequences, its own way to stop each row at its step.

    python bench/bench_cogol_seeds.py [--protocol tracking] [--seeds 5] [--rounds 4] [--vae-repeats 5]
        [--num-envs N] [--vae-pretrain-steps N]   (overrides of the protocol's, for a quick check)

stdout ends with one JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # this working tree's package, not an installed copy
sys.path.insert(0, str(REPO / "bench"))

from cogol_ros.learn import trainer as trainer_mod  # noqa: E402
from cogol_ros.learn.belief import StreamingBelief  # noqa: E402
from cogol_ros.learn.sac import SAC  # noqa: E402
from cogol_ros.learn.seed_gru import gru_at_steps  # noqa: E402
from cogol_ros.learn.trainer import Trainer  # noqa: E402
from cogol_ros.learn.vae import ContextVAE, VAETrainer  # noqa: E402
from bench_cogol import CallTimer  # noqa: E402

ALGOS = ("situational", "cogol-no-offdyn", "cogol")
BASELINE = "situational"
TARGET_RATIO = 1.3
PIECES = {
    "sac.update": (SAC, "update"),
    "sac.act": (SAC, "act"),
    "vae.update": (VAETrainer, "update_seeds"),
    "belief.update": (StreamingBelief, "update"),
    "relabel": (trainer_mod, "relabel"),
    "test_beliefs": (trainer_mod, "full_sequence_beliefs"),
}


def protocol_config(name: str, algo: str, seed: int, rounds: int, num_envs: int | None = None,
                    vae_pretrain_steps: int | None = None):
    """The protocol's TrainConfig for `algo`, shortened to one random warm-up round and `rounds` learning
    rounds (optionally with fewer envs or VAE pretraining updates, for a quick check)."""
    from dataclasses import asdict

    from lab import reproduce
    from lab.reproduce.runs import train_config

    classes = {"tracking": reproduce.TrackingExperiment, "cheetah": reproduce.CheetahExperiment,
               "inventory": reproduce.InventoryExperiment}
    if name not in classes:
        raise ValueError(f"--protocol {name!r}: one of {', '.join(classes)}")
    exp = classes[name]()
    cfg = train_config(algo, seed, asdict(exp))
    if num_envs is not None:
        cfg.num_envs = num_envs
    if vae_pretrain_steps is not None:
        cfg.vae_pretrain_steps = vae_pretrain_steps
    per_round = cfg.num_envs * trainer_mod.get_spec(cfg.env, **cfg.env_kwargs).episode_length
    cfg.learning_starts, cfg.total_steps = per_round, per_round * (rounds + 1)
    return cfg


def bench_training(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    seeds = list(range(args.seeds))
    groups, pretrain = {}, {}
    for algo in ALGOS:
        cfg = protocol_config(args.protocol, algo, 0, args.rounds, args.num_envs, args.vae_pretrain_steps)
        st = Trainer(cfg, [out / algo / str(s) for s in seeds], seeds)
        t = time.perf_counter()
        if st.vae_trainer is not None:  # what Trainer.run does once before the first round
            st._pretrain_vae()
            pretrain[algo] = {"seconds": time.perf_counter() - t, "updates": cfg.vae_pretrain_steps}
        groups[algo] = st
    timers = CallTimer()
    for key, (obj, attr) in PIECES.items():
        timers.wrap(obj, attr, key)
    seconds: dict[str, list[float]] = {a: [] for a in ALGOS}
    steps: dict[str, list[int]] = {a: [] for a in ALGOS}
    try:
        for r in range(args.rounds + 1):
            for algo in ALGOS[r % len(ALGOS):] + ALGOS[:r % len(ALGOS)]:
                st = groups[algo]
                timers.current, s0, t = algo, st.steps, time.perf_counter()
                st._episode()
                seconds[algo].append(time.perf_counter() - t)
                steps[algo].append((st.steps - s0) * len(seeds))
    finally:
        timers.restore()
    learning = list(range(1, args.rounds + 1))  # round 0 is the random warm-up
    out_: dict[str, Any] = {}
    base = sum(seconds[BASELINE][r] for r in learning) / sum(steps[BASELINE][r] for r in learning)
    for algo in ALGOS:
        n = sum(steps[algo][r] for r in learning)
        per_step = sum(seconds[algo][r] for r in learning) / n
        # the warm-up round is outside `learning`, so the pieces are scaled by the learning rounds' share
        total = sum(seconds[algo])
        share = sum(seconds[algo][r] for r in learning) / total
        pieces = {k: v * share / n * 1e6 for k, v in timers.seconds[algo].items()}
        pieces["rest"] = per_step * 1e6 - sum(pieces.values())
        out_[algo] = {"us_per_seed_step": per_step * 1e6, "ratio": per_step / base,
                      "median_round_ratio": statistics.median(seconds[algo][r] / seconds[BASELINE][r] for r in learning),
                      "breakdown_us_per_seed_step": pieces}
        if algo in pretrain:
            out_[algo]["vae_pretrain_s"] = pretrain[algo]["seconds"]
            out_[algo]["ms_per_vae_pretrain_update"] = pretrain[algo]["seconds"] / pretrain[algo]["updates"] * 1e3
    return {"variants": out_, "seed_steps_per_round": steps[BASELINE][0]}


def _time(fn, repeats: int) -> float:
    fn()  # untimed first call
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats


def bench_vae(args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """The VAE update, seeds together against each alone, and the encoder pass against nn.GRU over whole
    sequences."""
    cfg = protocol_config(args.protocol, "cogol", 0, 1, args.num_envs, args.vae_pretrain_steps)
    seeds = list(range(args.seeds))
    trainer = Trainer(cfg, [out / f"vae{s}" for s in seeds], seeds)
    pools = [trainer._pretrain_pool(r) for r in trainer.runs]
    vcfg = trainer.runs[0].vae.config
    solo = [VAETrainer(ContextVAE(vcfg, seed=s)) for s in seeds]
    for t, p in zip(solo, pools):
        t.models[0].fit_normalizer(p)
    model = trainer.vae_trainer
    rngs = [np.random.default_rng(s) for s in seeds]
    batched_s = _time(lambda: model.update_seeds(pools, 1, rngs), args.vae_repeats)
    solo_s = _time(lambda: [t.update(p, 1, r) for t, p, r in zip(solo, pools, rngs)], args.vae_repeats)

    gen = torch.Generator().manual_seed(0)
    b, length = vcfg.batch_size, pools[0].shape[1]
    feats = torch.randn(args.seeds, b, length, 2 * vcfg.situation_dim + 1, generator=gen)
    steps = torch.randint(0, length, (args.seeds, b), generator=gen)
    grus = [ContextVAE(vcfg, seed=s).gru for s in range(args.seeds)]
    stacked = [torch.stack([getattr(g, n) for g in grus]).detach().requires_grad_()
               for n in ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")]

    def whole():
        for s, g in enumerate(grus):
            out_, _ = g(feats[s])
            out_[torch.arange(b), steps[s]].sum().backward()

    def packed():  # nn.GRU's own way to stop rows early: a packed sequence of each row's t + 1 steps
        for s, g in enumerate(grus):
            seq = nn.utils.rnn.pack_padded_sequence(feats[s], steps[s] + 1, batch_first=True, enforce_sorted=False)
            g(seq)[1][0].sum().backward()

    def at_steps():
        gru_at_steps(feats, steps, *stacked).sum().backward()

    whole_s, at_s = _time(whole, args.vae_repeats), _time(at_steps, args.vae_repeats)
    packed_s = _time(packed, args.vae_repeats)
    return {"seeds": args.seeds, "batch_size": b, "sequence_length": length, "hidden": vcfg.hidden,
            "ms_batched_update": batched_s * 1e3, "ms_solo_updates": solo_s * 1e3, "batched_speedup": solo_s / batched_s,
            "ms_nn_gru_whole": whole_s * 1e3, "ms_gru_at_steps": at_s * 1e3, "encoder_speedup": whole_s / at_s,
            "ms_nn_gru_packed": packed_s * 1e3, "packed_over_whole": packed_s / whole_s}


def print_report(res: dict[str, Any]) -> None:
    v, w = res["training"]["variants"], 17
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
          f"{res['threads']} thread(s), load average {res['load_avg_1min_start']:.2f} at start, "
          f"{res['load_avg_1min_end']:.2f} at end")
    print(f"protocol {res['protocol']}, {res['seeds']} seeds as one batched model, {res['rounds']} learning rounds "
          f"of {res['training']['seed_steps_per_round']} seed steps")
    print(f"{'per seed env step':<28}" + "".join(f"{a:>{w}}" for a in ALGOS))
    print(f"{'wall time (us)':<28}" + "".join(f"{v[a]['us_per_seed_step']:>{w}.1f}" for a in ALGOS))
    print(f"{'ratio vs situational':<28}" + "".join(f"{v[a]['ratio']:>{w}.3f}" for a in ALGOS)
          + f"   (target <= {TARGET_RATIO})")
    print(f"{'median round ratio':<28}" + "".join(f"{v[a]['median_round_ratio']:>{w}.3f}" for a in ALGOS))
    print("breakdown (us per seed env step):")
    for key in [*PIECES, "rest"]:
        print(f"  {key:<26}" + "".join(f"{v[a]['breakdown_us_per_seed_step'].get(key, float('nan')):>{w}.1f}"
                                       for a in ALGOS))
    for a in ALGOS:
        if "vae_pretrain_s" in v[a]:
            print(f"one-off VAE pretraining, {a}: {v[a]['vae_pretrain_s']:.1f} s "
                  f"({v[a]['ms_per_vae_pretrain_update']:.1f} ms per batched update of {res['seeds']} seeds)")
    q = res["vae"]
    print(f"VAE update, {q['seeds']} seeds: batched {q['ms_batched_update']:.1f} ms, solo one after another "
          f"{q['ms_solo_updates']:.1f} ms: {q['batched_speedup']:.2f}x")
    print(f"encoder pass + backward: gru_at_steps {q['ms_gru_at_steps']:.1f} ms, nn.GRU over whole sequences "
          f"{q['ms_nn_gru_whole']:.1f} ms: {q['encoder_speedup']:.2f}x; nn.GRU on packed sequences stopping at each "
          f"row's step {q['ms_nn_gru_packed']:.1f} ms ({q['packed_over_whole']:.2f}x the whole pass)")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--protocol", default="tracking", choices=("tracking", "cheetah", "inventory"),
                   help="the reproduce experiment whose (latest) training config is used")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--rounds", type=int, default=4, help="timed learning rounds (after one warm-up round)")
    p.add_argument("--vae-repeats", type=int, default=5, help="timed calls of each VAE update variant")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--num-envs", type=int, default=None, help="override the protocol's (a quick check)")
    p.add_argument("--vae-pretrain-steps", type=int, default=None, help="override the protocol's (a quick check)")
    args = p.parse_args(argv)
    for name in ("seeds", "rounds", "vae_repeats", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1")
    torch.set_num_threads(args.threads)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-cogol-seeds-") as tmp:
        training = bench_training(args, Path(tmp))
        vae = bench_vae(args, Path(tmp))
    res = {"protocol": args.protocol, "seeds": args.seeds, "rounds": args.rounds, "threads": args.threads,
           "load_avg_1min_start": load, "load_avg_1min_end": os.getloadavg()[0], "training": training, "vae": vae,
           "ratio": training["variants"]["cogol"]["ratio"]}
    print_report(res)
    print(json.dumps(res))
    return res


if __name__ == "__main__":
    main()
