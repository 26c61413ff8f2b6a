"""What COGOL's relabelled tuples get wrong on lost sales (`lab/scripts/lost_sales_relabel_check.py` runs it on a trained
run; docs/results.md 7.2 reports it).

In the literature's lost-sales problem the order is placed before the period's demand, and a warehouse records
sales, min(demand, units on the shelf): the next situation c' is not exogenous, it depends on the stock the agent
held, and s' (the stock left) and r (the period's cost) are made by the training demand. A relabelled tuple
(s, c, b~, a, r, s', c~', b~) keeps s' and r and swaps c' for the decoder's c~' ~ p_theta(c' | c, z~). Per tuple
(`summarise`):

- "infeasible": imagined sales above the units on the shelf that period (on hand left + real sales);
- "flag contradicts": the imagined stock-out flag (>= 0.5) disagrees with whether the imagined sales emptied
  that shelf (a stock-out is sales = shelf);
- "left mismatch": |imagined sales - real sales|, the on hand s' would have to change by to agree with c~';
- against the test process: with d ~ the test sequence's own process (its z) on the same shelf, the test
  period's sales min(d, shelf) and stock-out, the mean imagined and true sales and the stock-out shares, and the
  mean |imagined - test sales| beside its floor, that of a second independent draw of the same test period.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def check(run_dir: Path, episodes: int = 1, seed: int = 0) -> dict:
    """Roll the run's policy (stochastic, as training collects) over `episodes` rounds of its training envs and
    score a relabelling of every tuple (`offdyn.relabel`'s draw, with the test sequence j kept)."""
    import torch

    from cogol_ros.envs.demand_families import FAMILIES
    from cogol_ros.envs.lost_sales_env import draw
    from cogol_ros.learn.offdyn import full_sequence_beliefs, relabel
    from cogol_ros.learn.trainer import Trainer
    from cogol_ros.learn.belief import StreamingBelief

    torch.set_num_threads(1)
    trainer = Trainer.resume(run_dir)
    r = trainer.runs[0]
    if r.vae is None or r.offline is None:
        raise ValueError(f"{run_dir}: not a run that relabels (no VAE or no offline test sequences)")
    beliefs = full_sequence_beliefs(r.vae, r.offline.sequences)
    test_z = np.asarray(r.offline.z)
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    rows = []
    for e in range(episodes):
        obs, info = r.env.reset(seed=10_000 + e)
        tracker = StreamingBelief(r.vae, trainer.cfg.num_envs)
        x = trainer._agent_input(obs, tracker.update(obs["situation"]), info["z"])[None]
        for t in range(trainer.spec.episode_length):
            action = trainer.agent.act(x)[0]
            nxt, _, term, trunc, info = r.env.step(action)
            n = len(action)
            j = torch.randint(len(beliefs.mean), (n,), generator=gen)  # the trainer's draw, kept to score it
            _, c_t = relabel(r.vae, beliefs, obs["situation"], gen, index=j)
            shelf = info["on_hand"] + info["sales"]
            d_test = draw(test_z[j.numpy()], np.full(n, t), rng)
            d_again = draw(test_z[j.numpy()], np.full(n, t), rng)  # the floor: a second draw of the same period
            rows.append(np.column_stack([j.numpy(), c_t[:, 0], c_t[:, 1], shelf, info["sales"], info["stockout"],
                                         np.minimum(d_test, shelf), d_test >= shelf, np.minimum(d_again, shelf)]))
            if (term | trunc).all():
                break
            obs = nxt
            x = trainer._agent_input(obs, tracker.update(obs["situation"]), info["z"])[None]
    a = np.concatenate(rows)
    j, *cols = a.T
    out = {"tuples": len(a), "pooled": summarise(*cols)}
    for z in np.unique(test_z, axis=0):
        rows_z = np.flatnonzero((test_z == z).all(axis=1))
        m = np.isin(j, rows_z)
        name = f"{FAMILIES[int(z[0])]}, mean {z[3]:g}" + (f", cycle {int(z[2])}" if z[2] > 1 else "")
        out.setdefault("per_test_process", {})[name] = summarise(*(v[m] for v in cols))
    return out


def summarise(sales_i, flag_i, shelf, sales, stock, sales_test, stock_test, sales_again) -> dict:
    emptied = sales_i >= shelf - 0.5  # imagined sales that take the whole shelf (units are whole)
    return {"n": int(len(shelf)), "infeasible_share": float(np.mean(sales_i > shelf + 0.5)),
            "flag_contradicts_share": float(np.mean((flag_i >= 0.5) != emptied)),
            "left_mismatch_mean": float(np.mean(np.abs(sales_i - sales))),
            "imagined_sales_mean": float(np.mean(sales_i)), "real_sales_mean": float(np.mean(sales)),
            "test_sales_mean": float(np.mean(sales_test)), "imagined_minus_test_sales_mae":
                float(np.mean(np.abs(sales_i - sales_test))),
            "test_redraw_sales_mae": float(np.mean(np.abs(sales_again - sales_test))),
            "imagined_stockout_share": float(np.mean(flag_i >= 0.5)), "real_stockout_share": float(np.mean(stock)),
            "test_stockout_share": float(np.mean(stock_test)), "shelf_mean": float(np.mean(shelf))}
