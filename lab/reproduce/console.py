"""What `cogol reproduce NAME` prints once a run is written: a few lines per experiment from its result dict.

Each experiment's `Experiment.lines` (`lab.reproduce.experiments`) is one of these, so the CLI does not branch on
experiment names and every experiment prints its own headline (the full tables are `lab/scripts/result_tables.py`'s).
"""
from __future__ import annotations

from typing import Any


def algorithm_table(result: dict[str, Any]) -> list[str]:
    """Tracking and cheetah: each algorithm's test score pooled over the test z, with its interval."""
    out = []
    for algo, row in result["table"].items():
        lo, hi = row["test_pooled"]["ci95"]
        out.append(f"{algo:>16}: test z pooled {row['test_pooled']['mean']:8.2f}  95% CI [{lo:.2f}, {hi:.2f}]")
    return out + confirmatory_claims(result)


def confirmatory_claims(result: dict[str, Any]) -> list[str]:
    """A confirmatory protocol's claims (`summary.confirmatory`), one line each; none for other protocols."""
    conf = result.get("summary", {}).get("confirmatory")
    if not conf:
        return []
    out = [f"confirmatory protocol {conf['protocol']!r}, Holm over {len(conf['claims'])} claims:"]
    for c in conf["claims"]:
        lo, hi = c["ci95"]
        out.append(f"  {'holds' if c['holds'] else 'not established'}: {c['name']} ({c['comparison']}, {c['where']}): "
                   f"{c['mean']:+.2f} [{lo:+.2f}, {hi:+.2f}], p {c['p']:.3g}, Holm {c['p_holm']:.3g}")
    return out


def belief(result: dict[str, Any]) -> list[str]:
    return [f"z = {z}: decoder's mean target speed {speed:.3f} rad/s, one-step angle RMSE {result['step_rmse'][z]:.4f} rad"
            for z, speed in result["mean_reconstructed_speed"].items()]


def theory(result: dict[str, Any]) -> list[str]:
    out = [f"{case['name']:>30}: transition coverage (paper) {str(case['transition_coverage']):5}  visitation "
           f"coverage {str(case['visitation_coverage']):5}  max relative error {case['error_relabel_max']:.3f}"
           for case in result["cases"]]
    em = result["estimated_model"]
    out += [f"{steps:>30} offline situations: mean |Q*(P_hat) - Q*_test| {err:.4f}"
            for steps, err in zip(em["offline_steps"], em["model_error_mean"])]
    return out


def deploy(result: dict[str, Any]) -> list[str]:
    return [f"{len(result['rows'])} test sequences through the node stack: max |ROS - offline| return "
            f"{result['max_abs_diff']:.3g}"]


def inventory(result: dict[str, Any]) -> list[str]:
    return [f"{method:>18}: mean profit over the test patterns {profit:8.2f}"
            for method, profit in result["test_pooled_profit"].items()] + confirmatory_claims(result)


def lost_sales(result: dict[str, Any]) -> list[str]:
    s = result["summary"]
    rep = s["ted_reproduction"]
    out = [f"mean long-run cost over the {len(s['instances'])} instances: BS {rep['mean_bs_cost']:.3f} (published "
           f"{rep['published_mean_bs_cost']}), CBS {rep['mean_cbs_cost']:.3f} (published {rep['published_mean_cbs_cost']})"]
    out += [f"{policy:>18}: {n} of {s['cells']} cells above the best published online method (95% lower bound)"
            for policy, n in s["cells_above_published_by_policy"].items()]
    return out


def lost_sales_learned(result: dict[str, Any]) -> list[str]:
    s = result["summary"]
    out = []
    for policy, n in s["cells_above_published"].items():
        rel = s["relative_to_cbs"].get(policy, {})
        out.append(f"{policy:>20}: {n} of {s['cells']} cells above the best published online method; at "
                   f"T = {rel.get('T')} {100 * rel.get('profit_at_T_mean_relative', float('nan')):+.2f}% of CBS with "
                   f"the true parameters, long-run cost {100 * rel.get('long_run_cost_mean_relative', float('nan')):+.2f}%")
    return out + paired_over_instances(s)


def paired_over_instances(summary: dict[str, Any]) -> list[str]:
    """Each comparison of `summary["paired_over_instances"]` ({comparison: {T: {mean, ci95, ...}}}), one line per T."""
    out = []
    for comparison, by_t in summary.get("paired_over_instances", {}).items():
        cells = ", ".join(f"T = {t}: {r['mean']:+.3f} [{r['ci95'][0]:+.3f}, {r['ci95'][1]:+.3f}]" for t, r in by_t.items())
        out.append(f"{comparison}: {cells}")
    return out


def lost_sales_offline(result: dict[str, Any]) -> list[str]:
    return paired_over_instances(result["summary"])
