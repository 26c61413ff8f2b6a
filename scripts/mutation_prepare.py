"""Make decorated functions visible to mutmut, in the mutation snapshot only (never the working tree).

mutmut 3 skips every function with a decorator other than @staticmethod/@classmethod, which would leave
off-dynamics relabelling (both functions are @torch.no_grad()) and a few others unmutated. This rewrites
`@torch.no_grad()` and `@property` on a def into the equivalent assignment after it
(`name = torch.no_grad()(name)`, `name = property(name)`), so mutmut trampolines the plain function.

Usage: python scripts/mutation_prepare.py FILE...
"""
from __future__ import annotations

import ast
import sys

WRAPPERS = {"torch.no_grad()": "torch.no_grad()", "property": "property"}


def rewrite(source: str) -> tuple[str, int]:
    lines = source.splitlines(keepends=True)
    edits = []  # (decorator line index, end line index, indent, name, wrapper)
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and len(node.decorator_list) == 1:
            wrapper = WRAPPERS.get(ast.unparse(node.decorator_list[0]))
            if wrapper is not None:
                deco = node.decorator_list[0].lineno - 1
                indent = lines[deco][:len(lines[deco]) - len(lines[deco].lstrip())]
                edits.append((deco, node.end_lineno, indent, node.name, wrapper))
    for deco, end, indent, name, wrapper in sorted(edits, reverse=True):
        lines.insert(end, f"{indent}{name} = {wrapper}({name})\n")
        del lines[deco]
    return "".join(lines), len(edits)


def main(paths: list[str]) -> None:
    for path in paths:
        with open(path, encoding="utf-8") as f:
            new, n = rewrite(f.read())
        with open(path, "w", encoding="utf-8") as f:
            f.write(new)
        print(f"{path}: {n} decorated functions made mutable", file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv[1:])
