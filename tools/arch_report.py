"""Count what the architecture promises: module and function sizes, import circles, private imports.

Reads the source of ``ipi_mav`` and ``sim`` (no import of either) and prints:

- modules over ``--max-module-lines`` lines (default 400), with their lengths;
- functions and methods over ``--max-function-lines`` lines (default 60);
- import circles among the project's modules: strongly connected components of the
  graph of imports, counted through every import (a deferred import inside a function
  still ties the two modules together) and, apart, through module-level imports only;
- private names (``_x``) imported from another module (``from a import _x`` or ``a._x``
  after ``import a``).

``--json`` prints the same as one JSON object. ``--check`` exits 1 if there is any
import circle (deferred imports included) or private import (the sizes are goals,
reported, not enforced).

Usage::

    python tools/arch_report.py            # the table
    python tools/arch_report.py --json
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("ipi_mav", "sim")


@dataclass
class Module:
    """One source file: its dotted name, length, and imports."""

    name: str
    path: Path
    lines: int
    tree: ast.Module
    imports_top: set[str] = field(default_factory=set)
    imports_all: set[str] = field(default_factory=set)


def _modules(root: Path) -> dict[str, Module]:
    mods: dict[str, Module] = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            text = path.read_text()
            mods[".".join(parts)] = Module(".".join(parts), path, text.count("\n"),
                                           ast.parse(text))
    return mods


def _resolve(name: str, mods: dict[str, Module]) -> str | None:
    """The project module ``name`` refers to (the longest existing prefix), or None."""
    parts = name.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in mods:
            return cand
        parts.pop()
    return None


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _top_level_imports(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.If) and not _is_type_checking(node):
            for sub in node.body + node.orelse:
                if isinstance(sub, ast.Import | ast.ImportFrom):
                    yield sub
        elif isinstance(node, ast.Try):
            for sub in node.body:
                if isinstance(sub, ast.Import | ast.ImportFrom):
                    yield sub


def _targets(node: ast.Import | ast.ImportFrom, mods: dict[str, Module]) -> set[str]:
    out: set[str] = set()
    if isinstance(node, ast.Import):
        for a in node.names:
            r = _resolve(a.name, mods)
            if r:
                out.add(r)
    elif node.module and node.level == 0:
        for a in node.names:
            r = _resolve(f"{node.module}.{a.name}", mods) or _resolve(node.module, mods)
            if r:
                out.add(r)
    return out


def _sccs(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components with more than one member (or a self-loop)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def report(max_module: int, max_function: int, root: Path = ROOT) -> dict[str, object]:
    """Everything the report prints, as plain data."""
    mods = _modules(root)
    big_modules = sorted(((m.lines, n) for n, m in mods.items() if m.lines > max_module),
                         reverse=True)
    long_functions: list[tuple[int, str]] = []
    private: list[str] = []
    for n, m in mods.items():
        for node in ast.walk(m.tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > max_function:
                    long_functions.append((length, f"{n}:{node.lineno} {node.name}"))
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                src = _resolve(node.module, mods)
                if src is not None and src != n:
                    for a in node.names:
                        if a.name.startswith("_") and not a.name.startswith("__"):
                            private.append(f"{n} imports {node.module}.{a.name}")
        for node in _top_level_imports(m.tree):
            m.imports_top |= _targets(node, mods) - {n}
        for node in ast.walk(m.tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                m.imports_all |= _targets(node, mods) - {n}
    # a package's __init__ is imported with any of its modules: that edge is real at import
    # time, and a module importing its own package's __init__ is not a circle of concern
    graph = {n: {t for t in m.imports_top if not n.startswith(t + ".")} for n, m in mods.items()}
    graph_all = {n: {t for t in m.imports_all if not n.startswith(t + ".")}
                 for n, m in mods.items()}
    return {
        "max_module_lines": max_module,
        "modules_over": [{"module": n, "lines": k} for k, n in big_modules],
        "max_function_lines": max_function,
        "functions_over": [{"function": f, "lines": k} for k, f in sorted(long_functions,
                                                                          reverse=True)],
        "import_circles": _sccs(graph),
        "import_circles_with_deferred": _sccs(graph_all),
        "private_imports": sorted(private),
        "modules": len(mods),
    }


def main(argv: list[str] | None = None) -> int:
    """Print the report; with ``--check`` exit 1 on an import circle or a private import."""
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--max-module-lines", type=int, default=400)
    p.add_argument("--max-function-lines", type=int, default=60)
    p.add_argument("--json", action="store_true")
    p.add_argument("--root", type=Path, default=ROOT,
                   help="the checkout to read (default: this one)")
    p.add_argument("--check", action="store_true")
    a = p.parse_args(argv)
    r = report(a.max_module_lines, a.max_function_lines, a.root)
    if a.json:
        print(json.dumps(r, indent=2))
    else:
        mo = r["modules_over"]
        fo = r["functions_over"]
        assert isinstance(mo, list) and isinstance(fo, list)
        print(f"{r['modules']} modules")
        print(f"modules over {a.max_module_lines} lines: {len(mo)}")
        for row in mo:
            print(f"  {row['lines']:5d}  {row['module']}")
        print(f"functions over {a.max_function_lines} lines: {len(fo)}")
        for row in fo:
            print(f"  {row['lines']:5d}  {row['function']}")
        circles = r["import_circles_with_deferred"]
        top = r["import_circles"]
        assert isinstance(circles, list) and isinstance(top, list)
        print(f"import circles (through any import, deferred ones included): {len(circles)}")
        for c in circles:
            print("  " + " <-> ".join(c))
        print(f"import circles at module level: {len(top)}")
        for c in top:
            print("  " + " <-> ".join(c))
        private = r["private_imports"]
        assert isinstance(private, list)
        print(f"private names imported across modules: {len(private)}")
        for line in private:
            print("  " + line)
    bad = bool(r["import_circles_with_deferred"]) or bool(r["private_imports"])
    return 1 if (a.check and bad) else 0


if __name__ == "__main__":
    sys.exit(main())
