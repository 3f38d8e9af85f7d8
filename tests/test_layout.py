"""Modules import only from modules above them in DESIGN.md's dependency chain."""

from __future__ import annotations

import ast
from pathlib import Path

import pinflex

ORDER = [
    "errors",
    "lie",
    "poly",
    "element",
    "beam",
    "reduction",
    "route_cache",
    "routes",
    "planform",
    "attachment",
    "aero",
    "spec",
    "assembly",
    "sim",
    "io",
    "viz",
    "verify",
    "bench",
    "cli",
]
ROOT = Path(pinflex.__file__).parent


def _rank(module: str) -> int:
    return ORDER.index(module.split(".")[0])


def _internal_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    pkg = path.relative_to(ROOT).parts[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(pkg[: len(pkg) - node.level + 1])
                mod = ".".join(base + ([node.module] if node.module else []))
                if not node.module:
                    for a in node.names:
                        target = ROOT.joinpath(*base, a.name)
                        if target.with_suffix(".py").exists() or target.is_dir():
                            found.add(".".join(base + [a.name]))
                    continue
                found.add(mod)
            elif node.module and node.module.startswith("pinflex."):
                found.add(node.module[len("pinflex.") :])
        elif isinstance(node, ast.Import):
            found.update(a.name[len("pinflex.") :] for a in node.names if a.name.startswith("pinflex."))
    return {m for m in found if m}


def test_every_module_is_in_the_dependency_order():
    for path in ROOT.rglob("*.py"):
        rel = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        if rel == "__init__":
            continue
        assert rel.split(".")[0] in ORDER, f"{rel} is not placed in the dependency order"


def test_modules_import_only_from_above():
    for path in ROOT.rglob("*.py"):
        rel = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        if rel == "__init__":
            continue
        me = _rank(rel)
        for dep in _internal_imports(path):
            if dep in ("", "__init__") or dep.startswith("verify") and rel.startswith("verify"):
                continue
            assert _rank(dep) < me or dep.split(".")[0] == rel.split(".")[0], f"{rel} imports {dep}"
