"""The shape of the code: short functions, none defined inside a loop, and a repository that cites only itself
(docs/design.md section 2)."""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pinflex

ROOT = Path(pinflex.__file__).resolve().parents[1]
PACKAGE = Path(pinflex.__file__).resolve().parent
MAX_LINES = 150


def _sources():
    return sorted(PACKAGE.rglob("*.py"))


def _functions(tree):
    return [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]


def test_no_function_is_longer_than_150_lines():
    long = []
    for path in _sources():
        for fn in _functions(ast.parse(path.read_text())):
            n = fn.end_lineno - fn.lineno + 1
            if n > MAX_LINES:
                long.append(f"{path.relative_to(ROOT)}:{fn.lineno} {fn.name} ({n} lines)")
    assert not long, long


def _time_loops(path: Path, tree):
    """The loops of the time integrators: every loop in the simulator package and in a ``simulate*`` function."""
    in_sim = "sim" in path.relative_to(PACKAGE).parts[:1]
    roots = [tree] if in_sim else [fn for fn in _functions(tree) if fn.name.startswith("simulate")]
    return [n for r in roots for n in ast.walk(r) if isinstance(n, (ast.For, ast.While, ast.AsyncFor))]


def test_no_function_is_defined_inside_a_time_loop():
    found, loops = [], 0
    for path in _sources():
        for loop in _time_loops(path, ast.parse(path.read_text())):
            loops += 1
            for node in ast.walk(loop):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert loops >= 10 and not found, found


def test_the_checks_catch_what_they_look_for(tmp_path):
    # the two syntax-tree checks above would fail on code like this
    src = "def f():\n" + "    x = 1\n" * MAX_LINES + "    for i in range(3):\n        g = lambda: i\n"
    tree = ast.parse(src)
    assert max(fn.end_lineno - fn.lineno + 1 for fn in _functions(tree)) > MAX_LINES
    loops = [n for n in ast.walk(tree) if isinstance(n, ast.For)]
    assert any(isinstance(m, ast.Lambda) for n in loops for m in ast.walk(n))


def _tracked_text_files():
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=False).stdout.split()
    files = [ROOT / f for f in out] if out else [p for p in ROOT.rglob("*") if ".venv" not in p.parts]
    return [p for p in files if p.is_file() and p.suffix in {".py", ".md", ".toml", ".urdf", ".txt", ""}]


def test_nothing_cites_a_document_outside_the_repository():
    outside = re.compile(r"DESIGN\.md|\.\./shared|shared/(paper|DESIGN)")
    bad = []
    for path in _tracked_text_files():
        if path.resolve() == Path(__file__).resolve():
            continue
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        bad += [f"{path.relative_to(ROOT)}:{i + 1}" for i, line in enumerate(text.splitlines()) if outside.search(line)]
    assert not bad, bad


def test_cited_documents_exist():
    cited = re.compile(r"docs/[\w./-]+\.md")
    missing = set()
    for path in _tracked_text_files():
        try:
            text = path.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        missing |= {m for m in cited.findall(text) if not (ROOT / m).is_file()}
    assert (ROOT / "docs" / "design.md").is_file() and not missing, missing


def _set_attribute_targets(tree):
    """``(function, target name, annotation)`` of every ``object.__setattr__(target, ...)`` in a module."""
    out = []
    for fn in _functions(tree):
        notes = {a.arg: ast.unparse(a.annotation) if a.annotation is not None else None for a in fn.args.args}
        for node in ast.walk(fn):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "__setattr__"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "object"
                and node.args
                and isinstance(node.args[0], ast.Name)
            ):
                name = node.args[0].id
                out.append((fn.name, name, notes.get(name)))
    return out


def test_no_module_writes_into_another_modules_frozen_objects():
    # a frozen object is changed only by its own class (its own __post_init__ or methods) or by the
    # module that defines its class (a cache built once); other modules keep their tables themselves
    bad, seen = [], 0
    for path in _sources():
        tree = ast.parse(path.read_text())
        classes = {n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)}
        for fn, target, note in _set_attribute_targets(tree):
            seen += 1
            if target != "self" and (note is None or note.strip("'\"") not in classes):
                bad.append(f"{path.relative_to(ROOT)}: {fn} writes into {target}: {note}")
    assert seen >= 10 and not bad, bad
