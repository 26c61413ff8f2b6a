"""The changed lines of every surviving (or untested) mutant, read from mutmut's mutants/ folder.

Usage (in the mutation snapshot): python scripts/mutation_survivors.py [STATUS_CODES] > survivors.txt
STATUS_CODES: comma-separated mutmut exit codes to list (default "0,33": survived, no tests).
"""
from __future__ import annotations

import ast
import difflib
import json
import pathlib
import sys


def functions(source: str) -> dict[str, str]:
    tree = ast.parse(source)
    return {n.name: ast.get_source_segment(source, n) for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and "__mutmut_" in n.name}


def main(codes: set[str]) -> None:
    for meta in sorted(pathlib.Path("mutants").rglob("*.py.meta")):
        funcs = functions(meta.with_suffix("").read_text(encoding="utf-8"))
        for key, code in json.loads(meta.read_text(encoding="utf-8"))["exit_code_by_key"].items():
            if str(code) not in codes:
                continue
            short = key.rsplit(".", 1)[-1]
            orig = funcs.get(short.split("__mutmut_")[0] + "__mutmut_orig", "").splitlines()
            diff = difflib.unified_diff(orig, funcs.get(short, "").splitlines(), lineterm="", n=0)
            print(f"{key} [{'survived' if str(code) == '0' else 'no tests' if str(code) == '33' else code}]")
            for line in diff:
                if line[:1] in "+-" and line[:3] not in ("+++", "---") and not line[1:].strip().startswith("def "):
                    print("    " + line[0] + " " + line[1:].strip())


if __name__ == "__main__":
    main(set((sys.argv[1] if len(sys.argv) > 1 else "0,33").split(",")))
