"""Modules import only from modules above them in docs/design.md's dependency chain (section 2), and no module
imports another module's underscore names."""

from __future__ import annotations

import ast
from pathlib import Path

import pinflex

ORDER = [
    "errors",
    "kernels",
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
    "urdf",
    "io",
    "viz",
    "verify",
    "sweep",
    "budget",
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


def _module_of(path: Path) -> str:
    """The dotted name of a module file under ``pinflex/`` (a package's ``__init__`` is the package)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(["pinflex"] + (parts[:-1] if parts[-1] == "__init__" else parts))


def _resolve(path: Path, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` imports from."""
    if not node.level:
        return node.module or ""
    pkg = ["pinflex"] + list(path.relative_to(ROOT).parts[:-1])
    base = pkg[: len(pkg) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def _is_module(name: str) -> bool:
    """Whether a dotted ``pinflex`` name is a module or package of the source tree."""
    if name != "pinflex" and not name.startswith("pinflex."):
        return False
    target = ROOT.joinpath(*name.split(".")[1:])
    return target.with_suffix(".py").exists() or (target / "__init__.py").exists()


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _foreign_private_uses(path: Path) -> list[str]:
    """Every use in ``path`` of another pinflex module's underscore name: ``from X import _name`` and
    ``alias._name`` where ``alias`` (or a dotted chain from it) is a pinflex module bound by an import
    in the file. Dunders are excepted; a module's own names are its own business."""
    me = _module_of(path)
    tree = ast.parse(path.read_text())
    aliases: dict[str, str] = {}  # local name -> pinflex module
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            source = _resolve(path, node)
            for a in node.names:
                sub = f"{source}.{a.name}"
                if _is_module(sub):  # from package import module
                    aliases[a.asname or a.name] = sub
                if _private(a.name) and _is_module(source) and source != me:
                    found.append((node.lineno, f"from {source} import {a.name}"))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if _is_module(a.name):
                    if a.asname:
                        aliases[a.asname] = a.name
                    else:
                        aliases[a.name.split(".")[0]] = a.name.split(".")[0]
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)):
            continue
        chain, value = [], node.value
        while isinstance(value, ast.Attribute):
            chain.append(value.attr)
            value = value.value
        if not isinstance(value, ast.Name) or value.id not in aliases:
            continue
        module = ".".join([aliases[value.id]] + chain[::-1])
        if _is_module(module) and module != me:
            found.append((node.lineno, f"{module}.{node.attr}"))
    return [f"{path.relative_to(ROOT.parent)}:{line}: {use}" for line, use in sorted(found)]


def test_no_module_uses_another_modules_underscore_names():
    found = [use for path in sorted(ROOT.rglob("*.py")) for use in _foreign_private_uses(path)]
    assert not found, "underscore names used across modules (give them public names):\n" + "\n".join(found)
