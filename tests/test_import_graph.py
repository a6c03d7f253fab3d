"""The import graph of `coaxjax` has no cycles.

Every `import` statement counts, module level or inside a function (a lazy import that closes a
cycle still means two modules depend on each other). `from pkg import name` is an edge to the
submodule `pkg.name` when that is a module of the package, otherwise to `pkg` itself. The implicit
import of a parent package when a submodule is imported is not an edge (Python runs it for every
submodule; counting it would make every package a cycle with its own members).
"""

from __future__ import annotations

import ast
from pathlib import Path

import coaxjax

PACKAGE_DIR = Path(coaxjax.__file__).resolve().parent


def module_files() -> dict[str, Path]:
    """Dotted module name -> source file, for every module of the installed package."""
    mods = {}
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        rel = path.relative_to(PACKAGE_DIR.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def import_edges(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the package modules it imports (see module docstring for the rules)."""
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative import
                    anchor = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    targets.append(sub if sub in mods else base)
            for t in targets:
                if t in mods and t != mod:
                    edges[mod].add(t)
    return edges


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle as [a, b, ..., a], or None (iterative-free DFS; the graph has ~60 nodes)."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(edges[m]):
            if state.get(n) == 1:
                return [*stack[stack.index(n) :], n]
            if n not in state and (cycle := visit(n)):
                return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(edges):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_finder_sees_a_cycle():
    # The checker itself can fail: a two-module loop and a three-module loop are found.
    assert find_cycle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_edges_resolve_submodules_and_relative_imports(tmp_path):
    mods = {"p": tmp_path / "p" / "__init__.py", "p.x": tmp_path / "p" / "x.py"}
    mods["p.y"] = tmp_path / "p" / "y.py"
    for path in mods.values():
        path.parent.mkdir(exist_ok=True)
    mods["p"].write_text("from p import x\n")
    mods["p.x"].write_text("def f():\n    from . import y\n")
    mods["p.y"].write_text("from p import something\n")
    assert import_edges(mods) == {"p": {"p.x"}, "p.x": {"p.y"}, "p.y": {"p"}}


def test_no_import_cycles():
    mods = module_files()
    assert "coaxjax.config" in mods and "coaxjax.tune" in mods
    cycle = find_cycle(import_edges(mods))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


# docs/architecture.md, bottom to top. A module may import its own layer or the ones below.
# Every module must be named here (test_every_module_has_a_layer_and_a_row), by its own name or
# its package's.
LAYERS = (
    ("validation", "resources", "vehicle", "fastmath", "integrators", "metrics", "stats",
     "distributed",
     "findings", "results", "rundir", "studies", "worker", "loop", "rare_event", "envelope",
     "report"),
    ("dynamics", "guidance"),
    ("laws", "controllers", "gusts", "wind", "actuators", "delay", "sensors", "estimators",
     "navigation", "realism"),
    ("config",),
    ("rollout", "noise_space"),
    ("plots",),
    ("simulate", "sweep", "paper", "bench", "tune", "gusts.record", "rare_study", "worst_case"),
    ("cli", "__main__", "notebooks"),
)  # fmt: skip


def layer_of(module: str) -> int | None:
    """Layer index of a dotted coaxjax module (the most specific entry of LAYERS that names it)."""
    rel = module.split(".", 1)[1] if "." in module else ""
    for candidate in (rel, rel.split(".")[0]):
        for i, names in enumerate(LAYERS):
            if candidate in names:
                return i
    return None


def test_imports_point_down_the_layers():
    edges = import_edges(module_files())
    upward = [
        f"{a} -> {b}"
        for a, targets in edges.items()
        if a != "coaxjax"  # the package __init__ re-exports the public API
        for b in targets
        if layer_of(a) is not None and layer_of(b) is not None and layer_of(b) > layer_of(a)
    ]
    assert not upward, "imports against the layers of docs/architecture.md: " + ", ".join(upward)


ARCHITECTURE = PACKAGE_DIR.parent / "docs" / "architecture.md"


def documented(module: str, doc: str) -> bool:
    """Whether docs/architecture.md's module map names `module`: a top-level module as
    `name.py` (or `name/` for a package), a package's module as `pkg/name.py` or as `name` in
    backticks on the row of `pkg/`."""
    parts = module.split(".")[1:]
    if len(parts) == 1:
        return f"`{parts[0]}.py`" in doc or f"`{parts[0]}/`" in doc
    pkg, name = parts[0], ".".join(parts[1:])
    if f"`{pkg}/{name}.py`" in doc:
        return True
    rows = [ln for ln in doc.splitlines() if ln.startswith("|") and f"`{pkg}/`" in ln]
    return any(f"`{name}`" in row or f"`{name}.py`" in row for row in rows)


def test_every_module_has_a_layer_and_a_row():
    """A new module fails here until LAYERS places it and docs/architecture.md describes it."""
    mods = [m for m in module_files() if m != "coaxjax"]
    assert not [m for m in mods if layer_of(m) is None], "modules missing from LAYERS"
    doc = ARCHITECTURE.read_text()
    missing = [m for m in mods if m != "coaxjax.__main__" and not documented(m, doc)]
    assert not missing, "modules missing from docs/architecture.md's module map: " + ", ".join(
        missing
    )
    # the checker can fail: an invented module is neither placed nor documented
    assert layer_of("coaxjax.no_such_module") is None
    assert not documented("coaxjax.no_such_module", doc)
    assert not documented("coaxjax.tune.no_such_module", doc)
