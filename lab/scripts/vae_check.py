"""Why a context VAE's belief collapses, and which settings make it inform: the VAE alone (no RL), trained per
setting (`lab.checks.decoder_check.train_and_check`: pretrain on the offline test sequences, then the pool of
offline test and training sequences), then its belief separation and its decoder on fresh train and test sequences.
No return is read; the test sequences are situations only, the information the paper allows.

    python lab/scripts/vae_check.py cheetah-goal --out lab/results/cheetah/vae-check     # 10 settings, ~50 min on a core
    python lab/scripts/vae_check.py cheetah-goal --out lab/results/cheetah/vae-check --tables
    python lab/scripts/vae_check.py inventory --decoder gaussian --jump 0 --setting 1,1,1500 --setting 0.01,16,6000 \
        --out lab/results/inventory/vae-check        # other settings: --setting KL,STEPS,POOL_UPDATES (repeated)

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


def name(kl: float, steps: int, pool: int, reads: tuple[int, ...] | None = None, target: str = "residual") -> str:
    reads_part = "" if reads is None else "_reads" + ("-".join(map(str, reads)) or "none")
    target_part = "" if target == "residual" else f"_{target}"
    return f"kl{kl:g}_steps{steps}_updates{PRETRAIN + pool}{reads_part}{target_part}.json"


def parse_setting(text: str) -> tuple:
    """KL,STEPS,POOL[,READS]: READS the channels of c_t-1 the decoder reads, '-' separated ('none': none)."""
    kl, steps, pool, *reads = text.split(",")
    out = (float(kl), int(steps), int(pool))
    if reads:
        out += (() if reads[0] == "none" else tuple(int(i) for i in reads[0].split("-")),)
    return out


def run(env: str, out: Path, seed: int, jump: float | None, decoder: str, settings, target: str = "residual") -> None:
    import torch

    from lab.checks.decoder_check import train_and_check

    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    for kl, steps, pool, *reads in settings:
        path = out / name(kl, steps, pool, reads[0] if reads else None, target)
        if path.exists():
            continue
        res = train_and_check(env, decoder, kl_weight=kl, reconstruction_steps=steps, pretrain_steps=PRETRAIN,
                              pool_steps=pool, jump=jump, seed=seed, decoder_channels=reads[0] if reads else None,
                              decoder_target=target)
        path.write_text(json.dumps({decoder: res}, separators=(",", ":")))
        print(path, flush=True)


def tables(out: Path, settings, target: str = "residual") -> str:
    reading = any(len(s) > 3 for s in settings)
    rows = ["| KL weight | reconstruction steps | VAE updates | " + ("decoder reads | " if reading else "") +
            "between/within, train | accuracy, train | belief KL (nats), train | between/within, test | accuracy, test "
            "| on train sequences | on test sequences |",
            "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if reading else "")]
    for kl, steps, pool, *reads in settings:
        path = out / name(kl, steps, pool, reads[0] if reads else None, target)
        if not path.exists():
            continue
        d = next(iter(json.loads(path.read_text()).values()))
        tr, te = d["train"], d["test"]
        if tr.get("jump") is not None:  # jumps imagined forward / backward (true)
            jumps = [f"jumps {c['imagined_forward_jumps']:.3f} / {c['imagined_backward_jumps']:.3f} "
                     f"({c['true_forward_jumps']:.3f} / {c['true_backward_jumps']:.3f})" for c in (tr, te)]
        else:  # one-step prediction: the decoder's mean against the last value, as RMSE
            jumps = [f"RMSE decoder {c['rmse_decoder_mean']:.3f}, last value {c['rmse_last_value']:.3f}" for c in (tr, te)]
        read = ("" if not reading else "all of c | " if not reads else
                f"channels {', '.join(map(str, reads[0])) or 'none'} | ")
        rows.append(f"| {kl:g} | {steps} | {PRETRAIN + pool} | {read}{tr['belief_separation']['between_over_within']:.2f} | "
                    f"{tr['belief_separation']['nearest_centroid_accuracy']:.2f} | {tr['belief_separation']['belief_kl']:.2f} | "
                    f"{te['belief_separation']['between_over_within']:.2f} | "
                    f"{te['belief_separation']['nearest_centroid_accuracy']:.2f} | {jumps[0]} | {jumps[1]} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    ap.add_argument("--out", required=True, help="folder of the per-setting JSON files")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jump", type=float, default=0.2,
                    help="a step larger than this is a jump (cheetah: 0.2 m); 0: no jump shares (the RMSEs instead)")
    ap.add_argument("--decoder", default="mixture", help="the VAE's decoder (the env's protocols': cheetah mixture)")
    ap.add_argument("--setting", action="append", default=[], metavar="KL,STEPS,POOL[,READS]",
                    help="KL weight, reconstruction steps, pool updates, optionally the channels of c_t-1 the decoder "
                         "reads ('-' separated, 'none': none) (repeated; default: SETTINGS)")
    ap.add_argument("--target", default="residual", help="VAEConfig.decoder_target of every setting (residual, level)")
    ap.add_argument("--tables", action="store_true", help="only print the table of the files in --out")
    a = ap.parse_args()
    settings = [parse_setting(x) for x in a.setting] or SETTINGS
    if not a.tables:
        run(a.env, Path(a.out), a.seed, a.jump or None, a.decoder, settings, a.target)
    print(tables(Path(a.out), settings, a.target))


if __name__ == "__main__":
    main()
