"""The package's architecture as a rule (docs/ARCHITECTURE.md): one subpackage per pipeline stage,
imports only down the stage order, no cycles, no library module reaching into a command."""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "ibl_dr"

#: The stages, lowest first: a module may import its own stage and the ones before it.
LAYERS = ("core", "scene", "mitsuba", "offline", "perframe", "lighting", "render", "augment",
          "evaluate", "sequence", "cli")  # fmt: skip


def _module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def _imports(path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """``(imported ibl_dr module, line, function-local)`` of every import in ``path``."""
    out = []

    def visit(node, local):
        for ch in ast.iter_child_nodes(node):
            inner = local or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(ch, ast.ImportFrom) and ch.level == 0 and ch.module:
                if ch.module.startswith("ibl_dr"):
                    for a in ch.names:  # `from ibl_dr.x import module` imports that module
                        sub = f"{ch.module}.{a.name}"
                        out.append((sub if sub in known else ch.module, ch.lineno, local))
            elif isinstance(ch, ast.Import):
                out.extend(
                    (a.name, ch.lineno, local) for a in ch.names if a.name.startswith("ibl_dr")
                )
            visit(ch, inner)

    visit(ast.parse(path.read_text()), False)
    return out


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: {t for t, _, _ in _imports(p, set(mods)) if t != m} for m, p in mods.items()}


def test_every_module_lives_in_a_stage():
    loose = [m for m in _modules() if m != "ibl_dr" and _layer(m) not in LAYERS]
    assert not loose, f"modules outside the stage folders {LAYERS}: {loose}"


def test_imports_only_go_down_the_stage_order():
    mods = _modules()
    bad = []
    for m, p in mods.items():
        if m == "ibl_dr":
            continue
        for t, line, _ in _imports(p, set(mods)):
            if t == "ibl_dr":
                continue  # the package root: its version only (checked below)
            if LAYERS.index(_layer(t)) > LAYERS.index(_layer(m)):
                bad.append(f"{p.relative_to(PKG.parent)}:{line}: {m} imports {t}")
    assert not bad, "imports up the stage order:\n" + "\n".join(bad)


def test_library_modules_take_only_the_version_from_the_package_root():
    bad = []
    for m, p in _modules().items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "ibl_dr" and m != "ibl_dr":
                names = [a.name for a in node.names]
                if names != ["__version__"]:
                    bad.append(f"{m}: from ibl_dr import {', '.join(names)}")
    assert not bad, bad


def test_no_import_cycles():
    try:
        tuple(graphlib.TopologicalSorter(_graph()).static_order())
    except graphlib.CycleError as e:
        pytest.fail(f"import cycle: {' -> '.join(e.args[1])}")


def test_function_local_imports_of_the_package_say_why():
    """A function-local ``from ibl_dr…`` import only defers a heavy import, and says so on its
    line or the line before (``# deferred: …``)."""
    bad = []
    for p in _modules().values():
        lines = p.read_text().split("\n")
        for t, line, local in _imports(p, set(_modules())):
            here = lines[line - 1] + (lines[line - 2] if line > 1 else "")
            if local and "deferred:" not in here:
                bad.append(f"{p.relative_to(PKG.parent)}:{line}: {t}")
    assert not bad, "function-local imports without a reason:\n" + "\n".join(bad)


def test_the_layer_rule_catches_an_upward_import(tmp_path):
    """The checker itself: a core module importing a command is reported."""
    f = tmp_path / "x.py"
    f.write_text("def f():\n    from ibl_dr.cli.main import main\n")
    ((t, line, local),) = _imports(f, {"ibl_dr.cli.main"})
    assert (t, line, local) == ("ibl_dr.cli.main", 2, True)
    assert LAYERS.index(_layer(t)) > LAYERS.index("core")
