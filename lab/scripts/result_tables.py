"""Print the markdown tables of docs/results.md from a result file, by its experiment:

- tracking, cheetah (sections 1 and 3): returns per z and algorithm with the reference rows, the per-seed paired
  differences of the summary, the IQM over the test z, each agent against each fixed reference (per seed), COGOL against the oracle (the aim: within 10%) and
  the decoder check;
- inventory (appendix A.3): mean profit per 100-day episode [95% interval] / fill rate, per pattern and method; then
  the test-pooled profit, the per-seed paired differences of the summary and the aims;
- lost-sales-learned (section 7.2): per row the cells above the best published online method and the gaps to CBS
  with the true parameters, the rows paired over the instances, and per instance the cold-start profits and the
  long-run costs;
- scale-confirmatory (a lab script's protocol): per problem, the shipped files against CBS-true and the KM rule.

    python lab/scripts/result_tables.py lab/results/tracking/10-seeds/tracking.json
    python lab/scripts/result_tables.py lab/results/inventory/5-residual-gamma-0.9/inventory.json
    python lab/scripts/result_tables.py lab/results/lost-sales-learned/lyu16-learned/lost-sales-learned.json
    python lab/scripts/result_tables.py lab/results/lost-sales-scale/scale-confirmatory/result.json
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from cogol_ros.analysis.stats import paired_difference

METHODS = ("base-stock-tuned", "capped-base-stock", "ewma-order-up-to", "seasonal-order-up-to",
           "best-constant-level", "forecast-told-z", "situational", "cogol-no-offdyn", "cogol")
AGENTS = ("situational", "cogol-no-offdyn", "cogol")


def cell(row: dict | None, agent: bool) -> str:
    if row is None:
        return "-"
    ci = f" [{row['profit_ci95'][0]:.0f}, {row['profit_ci95'][1]:.0f}]" if agent else ""
    return f"{row['profit']:.0f}{ci} / {row['fill_rate']:.2f}"


def inventory_tables(result: dict) -> str:
    table, train, test = result["table"], result["train_patterns"], result["test_patterns"]
    methods = [m for m in METHODS if m in table]
    lines = ["| pattern | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for key in train + test:
        name = "CSV warehouse" if key == "history" else key
        tag = "train" if key in train else "test"
        lines.append(f"| {name} ({tag}) | " + " | ".join(cell(table[m].get(key), m in AGENTS) for m in methods) + " |")
    pooled = result["summary"]["pooled_test_profit"]
    best = max(pooled.values())
    lines.append("| **test pooled profit** | " + " | ".join(
        f"**{pooled[m]:.0f}**" if pooled[m] == best else f"{pooled[m]:.0f}" for m in methods) + " |")
    lines += ["", "| comparison | per-seed differences | mean | t 95% | bootstrap 95% | holds? |",
              "|---|---|---|---|---|---|"]
    for name, p in result["summary"]["paired"].items():
        diffs = ", ".join(f"{d:+.1f}" for d in p["diffs"])
        lines.append(f"| {name.replace('-', ' - ', 1)} | {diffs} | {p['mean']:+.1f} | [{p['ci95'][0]:+.1f}, "
                     f"{p['ci95'][1]:+.1f}] | [{p['ci95_bootstrap'][0]:+.1f}, {p['ci95_bootstrap'][1]:+.1f}] | "
                     f"{p['holds']} |")
    lines += ["", "aims: " + json.dumps(result["summary"].get("aims"))]
    return "\n".join(lines)


def _ci(r: dict, key: str = "ci95") -> str:
    return f"[{r[key][0]:+.1f}, {r[key][1]:+.1f}]"


def per_z_tables(result: dict) -> str:
    table, train_z, test_z = result["table"], result["train_z"], result["test_z"]
    algos = list(table)
    refs = result.get("reference", {})
    lines = ["| z | " + " | ".join(algos + list(refs)) + " |", "|---|" + "---|" * (len(algos) + len(refs))]
    for z in sorted(train_z + test_z, key=lambda k: [float(v) for v in k.split(",")]):
        tag = "test" if z in test_z else "train"
        cells = [f"{table[a]['per_z'][z]['mean']:.1f} [{table[a]['per_z'][z]['ci95'][0]:.1f}, "
                 f"{table[a]['per_z'][z]['ci95'][1]:.1f}]" for a in algos]
        cells += [f"{refs[r][z]:.1f}" if z in refs[r] else "-" for r in refs]
        z_cell = f"**{z} ({tag})**" if tag == "test" else f"{z} ({tag})"
        lines.append(f"| {z_cell} | " + " | ".join(cells) + " |")
    for pooled in ("test_pooled", "train_pooled"):
        cells = [f"{table[a][pooled]['mean']:.1f} [{table[a][pooled]['ci95'][0]:.1f}, {table[a][pooled]['ci95'][1]:.1f}]"
                 for a in algos]
        lines.append(f"| **{pooled.replace('_', ' ')}** | " + " | ".join(cells) + " |" + " |" * len(refs))
    summary = result["summary"]
    pairs = list(summary["paired"])
    lines += ["", f"Per-seed paired differences ({summary['seeds']} seeds; mean, t interval / bootstrap interval; "
                  "**bold**: both exclude 0):", "", "| z | " + " | ".join(pairs) + " |", "|---|" + "---|" * len(pairs)]

    def cell(r: dict) -> str:
        text = f"{r['mean']:+.1f} {_ci(r)} / {_ci(r, 'ci95_bootstrap')}"
        return f"**{text}**" if r["holds"] != "no" else text
    for z in test_z + train_z:
        tag = "test" if z in test_z else "train"
        lines.append(f"| {z} ({tag}) | " + " | ".join(cell(summary["paired"][p][z]) for p in pairs) + " |")
    for name in ("test", "train"):
        lines.append(f"| {name} pooled | " + " | ".join(cell(summary["paired_pooled"][p][name]) for p in pairs) + " |")
    iqm = summary["iqm"]["test"]
    lines += ["", "IQM over the test z (seeds x z, rliable's stratified bootstrap): " + ", ".join(
        f"{a} {iqm[a]['iqm']:.1f} [{iqm[a]['ci95'][0]:.1f}, {iqm[a]['ci95'][1]:.1f}]" for a in algos if a in iqm) + "."]
    for ref_name, ref in refs.items():
        lines += ["", f"Each agent against {ref_name} (a fixed reference, the same for every seed: per seed the agent's "
                  "return minus it; t interval / bootstrap interval; **bold**: both exclude 0):", "",
                  "| z | " + " | ".join(algos) + " |", "|---|" + "---|" * len(algos)]
        groups = [(f"{z} ({'test' if z in test_z else 'train'})", [z]) for z in test_z + train_z if z in ref]
        groups += [(f"{name} pooled", keys) for name, keys in (("test", test_z), ("train", train_z))
                   if all(k in ref for k in keys)]
        for label, keys in groups:
            cells = []
            for a in algos:
                runs = sorted((r for r in result["runs"] if r["algo"] == a), key=lambda r: r["seed"])
                vals = [float(np.mean([r["per_z"][k] for k in keys])) for r in runs]
                cells.append(cell(paired_difference(vals, [float(np.mean([ref[k] for k in keys]))] * len(vals))))
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    if "oracle" in table and "cogol" in table:
        lines += ["", "COGOL against the oracle (trained on the test z and told z); aim: within 10%:", "",
                  "| z | cogol | oracle | cogol / oracle (cost ratio) | within 10% |", "|---|---|---|---|---|"]
        for z in test_z:
            c, o = table["cogol"]["per_z"][z]["mean"], table["oracle"]["per_z"][z]["mean"]
            lines.append(f"| {z} | {c:.1f} | {o:.1f} | {c / o:.2f} | {'yes' if c >= 1.1 * o else 'no'} |")
    checked = [r for r in result["runs"] if r.get("decoder_check")]
    if checked and "true_speed" in next(iter(checked[0]["decoder_check"].values())):
        algos_v = [a for a in algos if any(r["algo"] == a for r in checked)]
        lines += ["", "Decoder check (target speed the decoder imagines with the full-sequence belief, rad/s; mean over "
                  "seeds, 8 fresh test sequences per z):", "",
                  "| z | true | " + " | ".join(algos_v) + " |", "|---|---|" + "---|" * len(algos_v)]
        for z in test_z:
            true = np.mean([r["decoder_check"][z]["true_speed"] for r in checked])
            cells = [f"{np.mean([r['decoder_check'][z]['imagined_speed'] for r in checked if r['algo'] == a]):.3f}"
                     for a in algos_v]
            lines.append(f"| {z} | {true:.3f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def lost_sales_tables(result: dict) -> str:
    from lab.reproduce.lost_sales_learned import markdown_table

    s = result["summary"]
    rows = list(result["per_policy"])
    out = [markdown_table(result), "", "| pair (over the 16 instances) | T | mean difference of profit per period "
           "[t 95%] | holds |", "|---|---|---|---|"]
    for pair, per in s["paired_over_instances"].items():
        for t, p in per.items():
            out.append(f"| {pair} | {t} | {p['mean']:+.3f} [{p['ci95'][0]:+.3f}, {p['ci95'][1]:+.3f}] | {p['holds']} |")
    head = " | ".join(f"{r} (se)" for r in rows)
    out += ["", f"| instance | T | {head} | online rule | best published online | CBS true |",
            "|---|---|" + "---|" * (len(rows) + 3)]
    for iid, row in s["instances"].items():
        for t, c in row["profit"].items():
            mine = " | ".join(f"{c[r]:.2f} ({c[r + '_se']:.2f})" for r in rows)
            pub = "-" if c["published_online"] is None else f"{c['published_online']:.1f}"
            out.append(f"| {iid} | {t} | {mine} | {c['online_rule']:.2f} | {pub} | {c['cbs_true']:.2f} |")
    out += ["", "| instance | CBS true (1000 x 5000) | " + " | ".join(f"{r} (se)" for r in rows) + " |",
            "|---|---|" + "---|" * len(rows)]
    for iid, row in s["instances"].items():
        mine = " | ".join(f"{row[r + '_cost']:.3f} ({row[r + '_cost_se']:.3f})" for r in rows)
        out.append(f"| {iid} | {row['cbs_cost']:.3f} | {mine} |")
    return "\n".join(out)


def scale_confirmatory_table(result: dict) -> str:
    """Per problem: each shipped file's profit over CBS-true's at T = 2000 and its two claims (the difference
    [95% t interval], "holds" after Holm) against 0.99 x CBS-true (T = 2000) and the online KM rule (T = 200)."""
    claims = {(c["agent"], "KM" in c["kind"], c["problem"]): c for c in result["claims"]}

    def claim(c: dict | None) -> str:
        if c is None:
            return "-"
        return f"{c['mean']:+.2f} [{c['ci95'][0]:+.2f}, {c['ci95'][1]:+.2f}]" + (" **holds**" if c["holds"] else "")

    last = max(result["relative_to_cbs_true"], key=int)
    rel = result["relative_to_cbs_true"][last]
    out = [f"| problem | learned / CBS-true, T = {last} | rule / CBS-true | learned - 0.99 x CBS-true | "
           "rule - 0.99 x CBS-true | learned - KM, T = 200 | rule - KM, T = 200 |", "|---|" + "---|" * 6]
    for key in rel:
        out.append(f"| {key} | {rel[key]['learned']:.3f} | {rel[key]['rule']:.3f} | "
                   + " | ".join(claim(claims.get((a, km, key))) for km in (False, True) for a in ("learned", "rule"))
                   + " |")
    return "\n".join(out)


def tables_for(result: dict) -> str:
    """The tables of a result file, by its experiment (or, for a lab script's result, its protocol)."""
    if result.get("protocol") == "scale-confirmatory":
        return scale_confirmatory_table(result)
    kind = result.get("experiment")
    if kind == "inventory":
        return inventory_tables(result)
    if kind == "lost-sales-offline":
        return lost_sales_offline_tables(result)
    return lost_sales_tables(result) if kind == "lost-sales-learned" else per_z_tables(result)


def lost_sales_offline_tables(result: dict) -> str:
    """The paired comparisons over the instances, then per instance each row's mean profit per period (se) at the
    first and the last T."""
    from lab.reproduce.lost_sales_offline import ROWS, markdown_table

    out = [markdown_table(result), ""]
    hs = [str(h) for h in result["protocol"]["horizons"]]
    for h in (hs[0], hs[-1]):
        out += [f"T = {h}:", "", "| instance | " + " | ".join(ROWS) + " | published online |",
                "|---|" + "---|" * (len(ROWS) + 1)]
        for iid, r in result["per_instance"].items():
            c = r["profit"][h]
            pub = "" if c["published_online"] is None else f"{c['published_online']:.1f}"
            out.append(f"| {iid} | " + " | ".join(f"{c[k]:.2f} ({c[k + '_se']:.2f})" for k in ROWS) + f" | {pub} |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result")
    a = ap.parse_args()
    with open(a.result) as f:
        result = json.load(f)
    print(tables_for(result))


if __name__ == "__main__":
    main()
