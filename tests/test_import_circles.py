"""No import circles inside the project's packages.

An edge is an import (top level or inside a function) from one module of a
package to another of the same top-level package; imports under
``if TYPE_CHECKING:`` do not count, and neither does a module importing its
own package's ``__init__``. The test reads the source with ``ast`` and fails
on every strongly connected component of more than one module (or a module
importing itself).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("scenes", "sensors", "datagen", "trainer")


def module_files(root: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``root/package``."""
    out = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST):
    """Every Import / ImportFrom node, skipping ``if TYPE_CHECKING:`` bodies."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def import_edges(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``name`` imports, resolved to the set ``modules``."""
    is_pkg = path.name == "__init__.py"
    package = name if is_pkg else name.rpartition(".")[0]
    targets = set()
    for node in _imports(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
            continue
        if node.level:
            anchor = package.split(".")
            anchor = anchor[: len(anchor) - (node.level - 1)]
            base = ".".join(anchor + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        for alias in node.names:
            # `from pkg import mod` names the submodule; `from mod import f` the module.
            sub = f"{base}.{alias.name}"
            targets.add(sub if sub in modules else base)
    return {t for t in targets if t in modules and t != package}


def circles(root: Path, package: str) -> list[list[str]]:
    """Strongly connected components of the package's import graph (Tarjan)."""
    modules = module_files(root, package)
    graph = {m: import_edges(m, p, modules) for m, p in modules.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    found = []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph[v]:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circles(package):
    found = circles(ROOT, package)
    assert not found, f"import circles in {package}/: {found}"


def test_a_deliberate_loop_is_caught(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n")
    (pkg / "c.py").write_text("from . import a\n")
    (pkg / "d.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\n")
    (pkg / "e.py").write_text("import pkg.d\n")
    assert circles(tmp_path, "pkg") == [["pkg.a", "pkg.c", "pkg.sub.b"]]


# The trainer's rooms, lowest first. A module may import its own room and the rooms of a lower rank;
# training and evaluation share a rank and never import each other (both score through scoring/).
# Top-level modules: errors and moved are leaves any room may import; cli and the package's
# __init__ sit above every room.
TRAINER_RANKS = {"model": 0, "data": 1, "run": 2, "scoring": 3, "training": 4, "evaluation": 4,
                 "export": 5, "commands": 6}
TRAINER_LEAVES = {"errors", "moved"}


def _room(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def wrong_way_imports(root: Path, package: str = "trainer") -> list[tuple[str, str]]:
    """(importer, imported) pairs that break `TRAINER_RANKS` between the rooms of `package`."""
    modules = module_files(root, package)
    bad = []
    for name, path in modules.items():
        src = _room(name)
        if src is None or src in ("cli", "__main__"):
            continue
        for dst_mod in sorted(import_edges(name, path, modules)):
            dst = _room(dst_mod)
            if dst is None or dst == src or dst in TRAINER_LEAVES:
                continue
            if src in TRAINER_LEAVES or dst not in TRAINER_RANKS or src not in TRAINER_RANKS \
                    or TRAINER_RANKS[dst] >= TRAINER_RANKS[src]:
                bad.append((name, dst_mod))
    return bad


def test_trainer_rooms_import_only_downwards():
    rooms = {p.name for p in (ROOT / "trainer").iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert rooms == set(TRAINER_RANKS), f"a room without a rank, or a rank without a room: {rooms ^ set(TRAINER_RANKS)}"
    assert not wrong_way_imports(ROOT), f"imports against the rooms' direction: {wrong_way_imports(ROOT)}"


def test_a_planted_wrong_way_import_is_caught(tmp_path):
    pkg = tmp_path / "trainer"
    for room in ("model", "training", "evaluation", "scoring"):
        (pkg / room).mkdir(parents=True)
        (pkg / room / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "errors.py").write_text("")
    (pkg / "model" / "net.py").write_text("from trainer import errors\n")  # a leaf: fine
    (pkg / "scoring" / "score.py").write_text("from trainer.model.net import x\n")  # downwards: fine
    (pkg / "training" / "fit.py").write_text("from trainer.scoring.score import y\n")  # downwards: fine
    (pkg / "evaluation" / "protocol.py").write_text("def f():\n    from trainer.training.fit import z\n")
    (pkg / "model" / "head.py").write_text("import trainer.scoring.score\n")
    assert sorted(wrong_way_imports(tmp_path)) == [("trainer.evaluation.protocol", "trainer.training.fit"),
                                                  ("trainer.model.head", "trainer.scoring.score")]


def private_imports(root: Path, packages=PACKAGES) -> list[str]:
    """`from X import _name` (a private name of another module) anywhere in `packages`; dunders and
    imports under ``if TYPE_CHECKING:`` aside. A module's private names are its own: one another
    module needs is public, or lives in a module of its own."""
    found = []
    for package in packages:
        for path in module_files(root, package).values():
            for node in _imports(ast.parse(path.read_text(), filename=str(path))):
                if not isinstance(node, ast.ImportFrom):
                    continue
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        found.append(f"{path.relative_to(root)}:{node.lineno}: from {'.' * node.level}"
                                     f"{node.module or ''} import {alias.name}")
    return found


def test_no_private_name_crosses_a_module_line():
    found = private_imports(ROOT)
    assert not found, "private names imported across modules:\n" + "\n".join(found)


def test_a_planted_private_import_is_caught(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("_x = 1\n__all__ = ['y']\n")
    (pkg / "b.py").write_text("from pkg.a import __all__\nfrom .a import _x\n")
    assert private_imports(tmp_path, ("pkg",)) == ["pkg/b.py:2: from .a import _x"]
