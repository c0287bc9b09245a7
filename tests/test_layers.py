"""The README's developer map is the import order: every crutchenv module
imports only modules listed above it (so the layers stay one-way), and
crutchenv never imports optimize below the CLI."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _map_order() -> list[str]:
    """The crutchenv entries of the README's map, in order (module or package names)."""
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## For developers"):].split("```")[1]
    lines = block.split("crutchenv/", 1)[1].split("\noptimize/", 1)[0].splitlines()[1:]
    names = []
    for line in lines:
        for entry in re.split(r",\s*", line.strip().split("  ")[0]):
            names.append(entry.removesuffix(".py").rstrip("/"))
    return names


def _imports(path: Path) -> set[str]:
    """crutchenv modules a file imports (top level or inside functions)."""
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level == 0 and mod.startswith("crutchenv"):
                parts = mod.split(".")[1:]
            elif node.level >= 1:
                parts = mod.split(".") if mod else []
                if node.level == 2 or path.parent.name in ("render", "commands", "plugins"):
                    parts = parts if node.level == 2 else [path.parent.name] + parts
            else:
                continue
            if parts and parts[0]:
                out.add(parts[0])
            else:
                out.update(a.name for a in node.names)
    return out


def test_every_crutchenv_module_is_on_the_map():
    order = _map_order()
    files = {p.stem for p in (ROOT / "crutchenv").glob("*.py")} - {"__init__"}
    packages = {p.name for p in (ROOT / "crutchenv").iterdir()
                if (p / "__init__.py").exists()}
    assert files | packages <= set(order), sorted((files | packages) - set(order))


def test_modules_import_only_what_the_map_lists_above_them():
    order = _map_order()
    wrong = []
    for i, name in enumerate(order):
        target = ROOT / "crutchenv" / name
        paths = list(target.glob("*.py")) if target.is_dir() else [target.with_suffix(".py")]
        for path in paths:
            for dep in _imports(path) & set(order):
                if dep != name and order.index(dep) > i:
                    wrong.append(f"{path.relative_to(ROOT)} imports {dep}")
    assert not wrong, wrong


def _optimize_imports(tree: ast.AST) -> list[ast.AST]:
    """The import statements of ``tree`` that name an optimize module."""
    out = []
    for node in ast.walk(tree):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                 [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0
                 else [])
        if any(n == "optimize" or n.startswith("optimize.") for n in names):
            out.append(node)
    return out


def test_crutchenv_never_imports_optimize_below_the_cli():
    """One exception (README, "For developers"): crutchenv/bdf2.py imports
    optimize.dynamics inside its functions only, for the second-order step's
    derivatives."""
    for path in (ROOT / "crutchenv").rglob("*.py"):
        if path.parent.name == "commands" or path.name == "cli.py":
            continue
        tree = ast.parse(path.read_text())
        found = _optimize_imports(tree)
        if path == ROOT / "crutchenv" / "bdf2.py":
            in_functions = {id(n) for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)
                            for n in _optimize_imports(f)}
            assert found and all(id(n) in in_functions for n in found), path
            assert {n.module for n in found} == {"optimize.dynamics"}, path
        else:
            assert not found, path
