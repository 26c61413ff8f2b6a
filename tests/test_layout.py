"""The house's floors. The core's subpackages in the order docs/architecture.md gives ("The core's layout"): each
imports only the ones before it (module-level and function-level imports alike). Above the core stand the node
packages, above them the bringup (`cogol_bringup`: the launcher, the launch file, the demo), and beside it the lab
(`lab`: experiments, research checks, scripts, results): nothing imports a package above its own floor."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LEVEL = {"config_json": -1, "envs": 0, "theory": 0, "data": 1, "learn": 2, "inventory": 3, "analysis": 4,
         "deploy": 4, "learners": 4, "cli": 5}
NODE_PACKAGES = ("sim_node", "policy_node", "node_runtime", "msgs_doc")
ABOVE_NODES = ("cogol_bringup", "lab")
FLOOR = {"cogol_ros": 0, "node_runtime": 1, "msgs_doc": 1, "sim_node": 2, "policy_node": 2, "cogol_bringup": 3,
         "lab": 4}
"""Top-level packages, lowest first: a package imports only packages on its floor or below."""


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {node.module} | ({f"{node.module}.{a.name}" for a in node.names} if node.module == "cogol_ros" else set())
    return out


def _sources(package: str):
    for path in sorted((ROOT / package).rglob("*.py")):
        if "results" not in path.relative_to(ROOT / package).parts:
            yield path


def test_each_subpackage_imports_only_the_ones_before_it():
    bad, seen = [], set()
    for path in _sources("cogol_ros"):
        rel = path.relative_to(ROOT / "cogol_ros")
        group = rel.parts[0].removesuffix(".py")
        if group == "__init__":
            continue
        assert group in LEVEL, f"{rel}: a subpackage docs/architecture.md does not place"
        seen.add(group)
        for name in _imports(path):
            parts = name.split(".")
            if parts[0] != "cogol_ros" or len(parts) < 2 or parts[1] not in LEVEL or parts[1] == group:
                continue
            if LEVEL[parts[1]] >= LEVEL[group]:
                bad.append(f"{rel} imports {name}")
    assert not bad, "\n".join(bad)
    assert seen == set(LEVEL)


def test_the_core_imports_no_node_package_no_bringup_and_no_lab():
    """`cogol_ros` is the library: it reads neither the nodes nor the launcher nor the experiments (the `cogol`
    subcommands of the packages above reach its CLI as `cogol.commands` entry points, not as imports)."""
    bad = [f"{path.relative_to(ROOT)} imports {name}" for path in _sources("cogol_ros") for name in _imports(path)
           if name.split(".")[0] in NODE_PACKAGES + ABOVE_NODES]
    assert not bad, "\n".join(bad)


def test_no_package_imports_one_above_its_floor():
    bad = []
    for package, floor in FLOOR.items():
        for path in _sources(package):
            for name in _imports(path):
                top = name.split(".")[0]
                if top in FLOOR and FLOOR[top] > floor:
                    bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, "\n".join(bad)
    assert not any(p.is_dir() for p in (ROOT / "cogol_ros" / "reproduce", ROOT / "docs" / "figures"))
