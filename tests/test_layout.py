"""The package layout's rules, checked on the source: no import cycles (function-level imports
included), a docstring on every package, and `models/` free of the simulator and the store: of
`bench` it imports `bench.core.vocabulary` alone, which imports only the standard library."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "models")


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, ast.Module]:
    return {
        _module_name(p): ast.parse(p.read_text())
        for package in PACKAGES
        for p in sorted((ROOT / package).rglob("*.py"))
    }


def _imports(tree: ast.Module, known: set[str]) -> set[str]:
    """Project modules a module imports anywhere in its body (typing-only imports excluded)."""
    typing_only = {
        id(n)
        for node in ast.walk(tree)
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING"
        for n in ast.walk(node)
    }
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                out.add(name)
    return out


def test_no_import_cycles() -> None:
    modules = _modules()
    known = set(modules)
    graph = {m: _imports(t, known) - {m} for m, t in modules.items()}
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        path.append(node)
        for nxt in graph[node]:
            if state.get(nxt) == 1:
                cycle = path[path.index(nxt) :] + [nxt]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        path.pop()
        state[node] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)


def test_every_package_says_what_it_holds() -> None:
    for init in sorted(ROOT.glob("bench/**/__init__.py")) + sorted(
        ROOT.glob("models/**/__init__.py")
    ):
        assert ast.get_docstring(ast.parse(init.read_text())), f"{init} has no docstring"


def test_models_import_neither_simulator_nor_store() -> None:
    modules = _modules()
    allowed = {"bench.core.vocabulary"}  # pure constants shared with the harness
    for name, tree in modules.items():
        if not name.startswith("models"):
            continue
        harness = {m for m in _imports(tree, set(modules)) if m.startswith("bench")}
        assert harness <= allowed, f"{name} imports {sorted(harness - allowed)}"
        text = ast.unparse(tree)
        assert "mani_skill" not in text and "sapien" not in text, name


def test_the_shared_vocabulary_imports_only_the_standard_library() -> None:
    """`bench.core.vocabulary` is the one module of `bench` that `models/` may import: it must stay
    plain constants, importing nothing of the project or of a third party."""
    import sys

    tree = ast.parse((ROOT / "bench" / "core" / "vocabulary.py").read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                for a in n.names}  # fmt: skip
    imported |= {n.module.split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and n.module}  # fmt: skip
    outside = {m for m in imported if m not in sys.stdlib_module_names and m != "__future__"}
    assert not outside, f"bench/core/vocabulary.py imports {sorted(outside)}"
