"""Why a context VAE's belief collapses, and which settings make it inform: the VAE alone (no RL), trained per
setting (`cogol_ros.analysis.decoder_check.train_and_check`: pretrain on the offline test sequences, then the pool of
offline test and training sequences), then its belief separation and its decoder on fresh train and test sequences.
No return is read; the test sequences are situations only, the information the paper allows.

    python scripts/vae_check.py cheetah-goal --out docs/figures/cheetah/vae-check     # 10 settings, ~50 min on a core
    python scripts/vae_check.py cheetah-goal --out docs/figures/cheetah/vae-check --tables

One JSON per setting, kl<KL>_steps<K>_updates<N>.json (N = 500 pretraining + the pool updates); a setting whose file
exists is not trained again.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

SETTINGS = ((1.0, 1, 1500), (0.03, 1, 1500), (0.005, 1, 1500), (1.0, 16, 1500), (0.03, 16, 1500), (0.005, 16, 1500),
            (1.0, 16, 6000), (0.03, 16, 6000), (0.005, 1, 6000), (0.005, 16, 6000))
"""(KL weight, reconstruction steps, pool updates) per setting: the paper's (1, one step) and the sequence ELBO's
per-step weight (1 / 199 transitions of a 200-step cheetah sequence, about 0.005), at the cheetah protocol's number
of VAE updates (about 2000) and at 3x that."""
PRETRAIN = 500


def name(kl: float, steps: int, pool: int) -> str:
    return f"kl{kl:g}_steps{steps}_updates{PRETRAIN + pool}.json"


def run(env: str, out: Path, seed: int, jump: float) -> None:
    import torch

    from cogol_ros.analysis.decoder_check import train_and_check

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    for kl, steps, pool in SETTINGS:
        path = out / name(kl, steps, pool)
        if path.exists():
            continue
        res = train_and_check(env, "mixture", kl_weight=kl, reconstruction_steps=steps, pretrain_steps=PRETRAIN,
                              pool_steps=pool, jump=jump, seed=seed)
        path.write_text(json.dumps({"mixture": res}, indent=1))
        print(path, flush=True)


def tables(out: Path) -> str:
    rows = ["| KL weight | reconstruction steps | VAE updates | between/within, train | accuracy, train | belief KL "
            "(nats), train | between/within, test | accuracy, test | forward / backward jumps imagined on train "
            "(true) | on test (true) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for kl, steps, pool in SETTINGS:
        path = out / name(kl, steps, pool)
        if not path.exists():
            continue
        d = json.loads(path.read_text())["mixture"]
        tr, te = d["train"], d["test"]
        jumps = [f"{c['imagined_forward_jumps']:.3f} / {c['imagined_backward_jumps']:.3f} "
                 f"({c['true_forward_jumps']:.3f} / {c['true_backward_jumps']:.3f})" for c in (tr, te)]
        rows.append(f"| {kl:g} | {steps} | {PRETRAIN + pool} | {tr['belief_separation']['between_over_within']:.2f} | "
                    f"{tr['belief_separation']['nearest_centroid_accuracy']:.2f} | {tr['belief_separation']['belief_kl']:.2f} | "
                    f"{te['belief_separation']['between_over_within']:.2f} | "
                    f"{te['belief_separation']['nearest_centroid_accuracy']:.2f} | {jumps[0]} | {jumps[1]} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    ap.add_argument("--out", required=True, help="folder of the per-setting JSON files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jump", type=float, default=0.2, help="a step larger than this is a jump (cheetah: 0.2 m)")
    ap.add_argument("--tables", action="store_true", help="only print the table of the files in --out")
    a = ap.parse_args()
    if not a.tables:
        run(a.env, Path(a.out), a.seed, a.jump)
    print(tables(Path(a.out)))


if __name__ == "__main__":
    main()
