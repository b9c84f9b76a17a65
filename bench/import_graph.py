"""The import graph between the project's packages, from the source (no import is executed).

Run: ``.venv/bin/python -m bench.import_graph [--root .]``.

For every top-level package (``fusion``, ``rig``, ...) the packages its modules import, split into
imports at module level and imports inside functions (lazy), and the cycles of the module-level
graph. Tests are not counted. Also the count of function-local imports (``import`` inside a function)
outside ``tests/``, and how many are deliberate: the line says ``lazy`` in a comment, or the module's
docstring has a "Lazy imports" paragraph saying why (start time, an optional package, an import
cycle); ``--list`` prints the others.
"""
from __future__ import annotations

import argparse
import ast
from pathlib import Path

PACKAGES = ("bench", "calib_wizard", "cli", "fusion", "pipeline", "rig", "rotations", "sensor", "server", "sim", "storage")


def _imports(path: Path) -> tuple[set[str], set[str]]:
    """Top-level names imported by one module: (at module level, inside a function)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top, lazy = set(), set()

    def names(node) -> list[str]:
        if isinstance(node, ast.Import):
            return [a.name.split(".")[0] for a in node.names]
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            return [node.module.split(".")[0]]
        return []

    def visit(node, in_func: bool) -> None:
        for child in ast.iter_child_nodes(node):
            f = in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            (lazy if in_func else top).update(names(child))
            visit(child, f)

    visit(tree, False)
    return top, lazy


def graph(root: Path) -> dict[str, tuple[set[str], set[str]]]:
    """``{package: (module-level imports of other packages, function-level ones)}``."""
    out = {}
    for pkg in PACKAGES:
        top, lazy = set(), set()
        for f in sorted((root / pkg).rglob("*.py")):
            t, z = _imports(f)
            top |= t
            lazy |= z
        out[pkg] = ({p for p in top if p in PACKAGES and p != pkg},
                    {p for p in lazy if p in PACKAGES and p != pkg})
    return out


def local_imports(root: Path) -> tuple[int, list[str]]:
    """``(count, [the ones not marked deliberate as file:line])`` of function-local imports outside
    ``tests/`` in the project's packages (and ``fleet``)."""
    n, unmarked = 0, []
    for pkg in (*PACKAGES, "fleet"):
        for f in sorted((root / pkg).rglob("*.py")):
            src = f.read_text(encoding="utf-8")
            tree = ast.parse(src)
            lines = src.splitlines()
            documented = "Lazy imports" in (ast.get_docstring(tree) or "")

            def visit(node, in_func: bool) -> None:
                nonlocal n
                for child in ast.iter_child_nodes(node):
                    if in_func and isinstance(child, (ast.Import, ast.ImportFrom)):
                        n += 1
                        if not documented and "lazy" not in lines[child.lineno - 1]:
                            unmarked.append(f"{f.relative_to(root)}:{child.lineno}")
                    visit(child, in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

            visit(tree, False)
    return n, unmarked


def cycles(edges: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Pairs of packages that reach each other (module-level edges)."""
    reach = {}
    for p in edges:
        seen, todo = set(), [p]
        while todo:
            for q in edges.get(todo.pop(), ()):
                if q not in seen:
                    seen.add(q)
                    todo.append(q)
        reach[p] = seen
    return sorted({tuple(sorted((a, b))) for a in edges for b in reach[a] if a != b and a in reach.get(b, ())})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--list", action="store_true", help="list the function-local imports not marked deliberate")
    args = ap.parse_args(argv)
    g = graph(args.root)
    for pkg, (top, lazy) in g.items():
        extra = sorted(lazy - top)
        print(f"{pkg:13s} -> {', '.join(sorted(top)) or '-'}" + (f"   (lazy: {', '.join(extra)})" if extra else ""))
    both = {p: top | lazy for p, (top, lazy) in g.items()}
    print("cycles (module level):", ", ".join(f"{a}<->{b}" for a, b in cycles({p: t for p, (t, _) in g.items()})) or "none")
    print("cycles (with lazy imports):", ", ".join(f"{a}<->{b}" for a, b in cycles(both)) or "none")
    n, unmarked = local_imports(args.root)
    print(f"function-local imports (outside tests/): {n}, deliberate (marked lazy): {n - len(unmarked)}")
    if args.list:
        print("\n".join(unmarked))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
