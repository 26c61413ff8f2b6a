"""The documents name only what is there: every lab/results path they cite exists, every protocol they name is in
its experiment's `VERSIONS`, every `cogol reproduce ... --out lab/results` writes the folder whose result they
quote, each summary row of docs/results.md quotes its experiment's `HEADLINE`, and each committed result lies in the
folder of the protocol its JSON records (its rule files in the rule set's shared folder)."""
import importlib.util
import json
import re
import shlex
from dataclasses import asdict
from pathlib import Path

import pytest

from lab.reproduce.experiments import EXPERIMENTS, plan

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", "docs/results.md", "docs/benchmarks.md", "docs/checkpoints.md", "docs/theory.md",
        *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "docs" / "results").glob("*.md"))]
FIGURES = ROOT / "lab" / "results"
PATH = re.compile(r"lab/results(?:/[^\s`'\")\]]*)?")
IMAGE = re.compile(r"\]\((figures/[^)\s]+)\)")
REPRODUCE = re.compile(r"cogol reproduce [^`#\n]*")
QUOTED = re.compile(r"[Pp]rotocols?\s+\**\"([^\"]+)\"")
SCRIPT_PROTOCOLS = {json.loads(f.read_text())["protocol"] for f in (ROOT / "lab" / "results").glob("**/protocol.json")}
"""The protocols of the lab's confirmatory scripts: a protocol.json committed before its run (`lab.protocols`)."""
ALL_PROTOCOLS = {v for e in EXPERIMENTS.values() for v in e.protocol.VERSIONS} | SCRIPT_PROTOCOLS


def text(doc: str) -> str:
    return (ROOT / doc).read_text()


def cited_paths() -> list[tuple[str, str]]:
    """(document, path relative to the checkout) of every lab/results path and figure link."""
    out = []
    for doc in DOCS:
        body = text(doc)
        out += [(doc, m.group(0).rstrip(".,;:")) for m in PATH.finditer(body)]
        out += [(doc, str(Path(doc).parent / m.group(1))) for m in IMAGE.finditer(body)]
    return out


def resolves(path: str) -> bool:
    """A cited path exists; a trained run's (under runs/, not committed) or a pattern's (<protocol>, *) folder above
    it does."""
    parts = Path(path).parts
    for i, part in enumerate(parts):
        if part == "runs" or "<" in part or "*" in part:
            return (ROOT.joinpath(*parts[:i])).is_dir()
    return (ROOT / path).exists()


def test_every_figures_path_the_docs_cite_exists():
    paths = cited_paths()
    assert len(paths) > 50  # the check reads the documents (a broken pattern would find none)
    missing = sorted({f"{doc}: {p}" for doc, p in paths if not resolves(p)})
    assert not missing, "\n".join(missing)


def reproduce_commands() -> list[tuple[str, str]]:
    """Every `cogol reproduce` command of the documents but the ones that show its form (<experiment>)."""
    return [(doc, m.group(0).strip()) for doc in DOCS for m in REPRODUCE.finditer(text(doc)) if "<" not in m.group(0)]


def command_plan(command: str):
    """(experiment, protocol, folder, --out) of a `cogol reproduce` command, read by the CLI's own parser."""
    from cogol_ros.cli import parse_kv, build_parser

    a = build_parser().parse_args(shlex.split(command)[1:])
    given = {"eval_episodes": a.eval_episodes, "steps": a.steps, "checkpoint": a.checkpoint,
             "seeds": None if a.seeds is None else tuple(int(s) for s in a.seeds.split(",")),
             "env_kwargs": parse_kv(a.env_arg) or None}
    exp, folder = plan(a.name, a.out, a.protocol, **{k: v for k, v in given.items() if v is not None})
    return a.name, exp.version, folder, a.out


def test_every_reproduce_command_names_a_protocol_of_its_experiment_and_writes_what_the_docs_quote():
    commands = reproduce_commands()
    assert len(commands) > 20
    for doc, command in commands:
        name, version, folder, out = command_plan(command)  # an unknown protocol or field raises here
        assert version in EXPERIMENTS[name].protocol.VERSIONS
        line = next(ln for ln in text(doc).splitlines() if command in ln)
        if out == "lab/results":  # a command that writes the committed results names the protocol it writes
            assert "--protocol" in command, f"{doc}: `{command}` leaves its protocol to the default"
        if out == "lab/results" and "not kept" not in line:
            assert (ROOT / folder / f"{name}.json").is_file(), f"{doc}: `{command}` writes {folder}, which has no result"


def test_every_protocol_the_docs_name_is_one():
    named = [(doc, m.group(1)) for doc in DOCS for m in re.finditer(r"--protocol\s+([\w.-]+)(?![\w.-]*/)", text(doc))
             if m.group(1) != "NAME"]  # (a path after --protocol is a script's protocol file, checked as a path)
    quoted = [(doc, m.group(1)) for doc in DOCS for m in QUOTED.finditer(text(doc))]
    assert len(named) > 15 and len(quoted) > 10
    unknown = sorted({f"{doc}: {p}" for doc, p in named + quoted if p not in ALL_PROTOCOLS})
    assert not unknown, unknown


SUMMARY = {"Tracking-1D": "tracking", "Belief": "belief", "Cheetah-Goal": "cheetah", "Inventory": "inventory",
           "Deployment": "deploy", "Theorem 3.1": "theory", "Lost sales, learned": "lost-sales-learned",
           "Lost sales, offline": "lost-sales-offline", "Lost sales": "lost-sales"}


def test_each_summary_row_quotes_its_experiments_headline_protocol():
    body = text("docs/results.md").split("## Summary", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in body.splitlines() if ln.startswith("| ") and not ln.startswith("| experiment")]
    seen = set()
    for row in rows:
        label = row.split("|")[1].strip()
        name = next((n for key, n in SUMMARY.items() if label.startswith(key)), None)
        assert name, f"a summary row of no experiment SUMMARY knows: {label}"
        first = QUOTED.search(label)
        if first and first.group(1) in SCRIPT_PROTOCOLS:  # a lab script's confirmatory protocol, not an experiment's
            continue
        assert first and first.group(1) == EXPERIMENTS[name].protocol.HEADLINE, row[:120]
        seen.add(name)
    assert seen == set(EXPERIMENTS), f"experiments without a summary row: {sorted(set(EXPERIMENTS) - seen)}"


def test_the_result_tables_commands_run_on_the_files_they_name():
    spec = importlib.util.spec_from_file_location("result_tables", ROOT / "lab/scripts/result_tables.py")
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    files = {m.group(1) for doc in DOCS for m in re.finditer(r"result_tables\.py\s+(lab/results/\S+\.json)", text(doc))}
    assert len(files) >= 5
    for f in sorted(files):
        result = json.loads((ROOT / f).read_text())
        out = tables.tables_for(result)
        assert out.count("\n|") > 5, f


RUNTIME = {"workers", "ray_address", "cogol_offline", "version", "checkpoint", "domain_id", "timeout",
           "forecast_alpha", "base_cover"}
"""Protocol fields a run fills in or that do not change what it measures (pool size, paths, its residual's base, a
version not recorded before protocols had names)."""


def disagreements(saved, want, path: str = "") -> list[str]:
    """Where a result's protocol block contradicts a protocol: fields it records that hold other values. A field it
    leaves None was left to the code's default then, and one the class no longer has is not compared."""
    if isinstance(saved, dict) and isinstance(want, dict):
        return [d for k in saved if k not in RUNTIME and k in want for d in disagreements(saved[k], want[k], f"{path}{k}.")]
    if saved is None or json.dumps(saved) == json.dumps(want):
        return []
    return [f"{path[:-1]}: {saved!r} recorded, the protocol has {want!r}"]


def committed_results() -> list[Path]:
    return sorted(p for name in EXPERIMENTS for p in (FIGURES / name).glob(f"*/{name}.json"))


@pytest.mark.parametrize("path", committed_results(), ids=lambda p: str(p.relative_to(FIGURES)))
def test_a_committed_result_lies_in_its_protocols_folder(path):
    from lab.reproduce.experiments import protocol

    name, folder = path.parent.parent.name, path.parent.name
    assert folder in EXPERIMENTS[name].protocol.VERSIONS, f"{folder} is not a protocol of {name}"
    result = json.loads(path.read_text())
    assert result["experiment"] == name
    if "protocol" in result:  # the theory and belief results before protocols had names record none
        want = json.loads(json.dumps(asdict(protocol(name, folder)[0])))
        assert not disagreements(result["protocol"], want)


def test_the_committed_results_cover_every_experiment_and_each_inventory_result_finds_its_rule_files():
    from cogol_ros.inventory.rules import DEPLOYABLE, load_rule
    from lab.reproduce.inventory import rules_folder

    without = set(EXPERIMENTS) - {p.parent.parent.name for p in committed_results()}
    assert not without, f"experiments without a committed result in lab/results/<name>/<protocol>/: {without}"
    checked = 0
    for path in (FIGURES / "inventory").glob("*/inventory.json"):
        result = json.loads(path.read_text())
        if "ewma-order-up-to" not in result.get("rules", {}):
            continue  # the first protocol tuned base-stock only and kept no rule files
        folder = rules_folder(result, path)
        for name, params in result["rules"].items():
            files = ({f"{name}.json": params} if name in DEPLOYABLE  # the references: one rule per pattern
                     else {f"{name}_{k.replace(',', '_')}.json": v for k, v in params.items()})
            for file, want in files.items():
                assert load_rule(folder / file).params == want, f"{path}: {folder / file}"
        checked += 1
    assert checked == 8  # protocols 2-6 with one SKU, 2-4 with three: two rule sets between them
    assert {d.name for d in (FIGURES / "inventory" / "rules").iterdir()} == {"1-sku", "3-skus"}


RESULTS_BUDGET = 8_000_000
"""Bytes of tracked result files (lab/results): compact JSON, 64-colour figures, no plot data a command regenerates."""


def test_the_tracked_results_stay_within_their_budget():
    import subprocess

    try:
        listed = subprocess.run(["git", "ls-files", "-z", "lab/results"], cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = [ROOT / f for f in listed.stdout.decode().split("\0") if f]
    assert len(files) > 100
    size = sum(f.stat().st_size for f in files if f.exists())
    assert size <= RESULTS_BUDGET, f"tracked lab/results: {size} bytes, over {RESULTS_BUDGET}"
    indented = [f for f in files if f.suffix == ".json" and f.stat().st_size > 20_000 and b"\n " in f.read_bytes()[:4000]]
    assert not indented, f"result JSON written indented (write it compactly): {indented[:3]}"


HEADLINE_CLAIMS = {"lab/results/tracking/confirmatory/tracking.json": 1, "lab/results/cheetah/confirmatory/cheetah.json": 1,
                   "lab/results/inventory/6-confirmatory/inventory.json": 1,
                   "lab/results/lost-sales-learned/lyu16-belief-seeds/lost-sales-learned.json": 3}
"""The results whose listed claims the summary quotes, and the decimals it quotes them with."""


def test_the_summary_quotes_every_listed_claim_as_its_result_json_has_it():
    """Each listed claim of a confirmatory result appears in the summary of docs/results.md as "mean [lo, hi]" with
    its Holm p, and the README's table quotes the same numbers wherever it quotes a claim."""
    summary = text("docs/results.md").split("## Summary", 1)[1]
    readme = text("README.md")
    for path, places in HEADLINE_CLAIMS.items():
        claims = json.loads((ROOT / path).read_text())["summary"]["confirmatory"]["claims"]
        assert claims, path
        for c in claims:
            quoted = f"{c['mean']:+.{places}f} [{c['ci95'][0]:+.{places}f}, {c['ci95'][1]:+.{places}f}]"
            assert quoted in summary, f"{path}: {c['name']}: {quoted} not in the summary"
            assert f"Holm p {c['p_holm']:.2g}" in summary, f"{path}: {c['name']}: Holm p {c['p_holm']:.2g}"
    intervals = re.findall(r"[+-]\d+\.\d+ \[[+-]\d+\.\d+, [+-]\d+\.\d+\]", readme.split("## Results", 1)[1].split("\n## ", 1)[0])
    assert len(intervals) >= 5
    for quoted in intervals:
        assert quoted in summary, f"README quotes {quoted}, which the summary of docs/results.md does not"


def test_the_results_summary_is_one_page():
    assert len(text("docs/results.md").splitlines()) <= 150
    rows = [ln for ln in text("docs/results.md").split("## Summary", 1)[1].splitlines() if ln.startswith("| ")]
    assert all(len(r) <= 1000 for r in rows), max(len(r) for r in rows)


def test_the_shipped_checkpoints_are_their_headline_protocols_and_the_page_quotes_their_cards():
    """Each shipped selection record (cogol_ros/assets/*_selection.json) is of its experiment's HEADLINE protocol,
    and docs/checkpoints.md quotes its seed, rank, training seconds and (retrained) its pooled score beside the
    protocol's row as the card has them."""
    assets = ROOT / "cogol_ros" / "assets"
    page = text("docs/checkpoints.md")
    tracking = json.loads((assets / "tracking_selection.json").read_text())
    inventory = json.loads((assets / "inventory_selection.json").read_text())
    for sel, name in ((tracking, "tracking"), (inventory, "inventory")):
        assert sel["protocol"] == EXPERIMENTS[name].protocol.HEADLINE == sel["headline"]["protocol"]
        assert sel["result"] == f"lab/results/{name}/{sel['protocol']}/{name}.json"
    for algo, card in tracking["algos"].items():
        row = (f"| `tracking_{algo}.safetensors` | {card['seed']}, {card['rank'].split(' (')[0]} | "
               f"{card['train_seconds']:.0f} s |")
        assert row in page, row
        assert f"**seed {card['seed']}**" in page
        if card["max_abs_difference"] > 1e-6:  # a difference that shows in the quoted digits
            assert (f"pooled test {card['pooled_test_return_retrained']:.2f} against the row's "
                    f"{card['pooled_test_return']:.2f}") in page
            assert f"at most {card['max_abs_difference']:.2f} per z" in page
        elif not card["reproduced"]:  # equal but for the last digits of the means
            assert f"at most {card['max_abs_difference']:.1e} per z" in page
    assert f"**seed {inventory['seed']}**" in page and f"trained for {inventory['train_seconds']:.0f} s" in page
    if not inventory["reproduced"]:
        assert (f"pooled test profit {inventory['pooled_test_profit_retrained']:.2f} against "
                f"{inventory['pooled_test_profit']:.2f}") in page
