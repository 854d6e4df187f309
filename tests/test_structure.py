"""The house's rules, read from the code's imports (ast; nothing is imported or run).

- ``surftrack_env`` (the env, the cell, the controller, the driver, the tuners) imports nothing
  from ``agents/`` or ``train/``, at module level or inside a function;
- the tuners import no training package (torch, Stable-Baselines3, optuna, …);
- there is no import circle among the modules of ``surftrack_env`` and ``agents``, nor among
  their packages (a package's imports are those of its modules), counting imports at module
  level and inside functions alike (a lazy import hides a circle, it does not remove it); only
  imports under ``if TYPE_CHECKING:`` (annotations, never run) are not counted.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAIN_ONLY = (
    "torch",
    "stable_baselines3",
    "optuna",
    "tensorboard",
    "cma",
    "sb3_contrib",
    "rl_zoo3",
    "ray",
    "sbi",
)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(
    path: Path, name: str | None = None, typing_too: bool = False
) -> Iterator[tuple[str, int]]:
    """(absolute module name, line) of every import in ``path`` (module ``name``), relative ones
    resolved; those under ``if TYPE_CHECKING:`` only with ``typing_too``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    name = name or _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    typing_only = {
        id(n)
        for block in ast.walk(tree)
        if isinstance(block, ast.If) and "TYPE_CHECKING" in ast.unparse(block.test)
        for stmt in block.body
        for n in ast.walk(stmt)
    }
    for node in ast.walk(tree):
        if id(node) in typing_only and not typing_too:  # `if TYPE_CHECKING:`: never run
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import mod` imports the submodule pkg.mod when there is one
            for a in node.names:
                yield f"{mod}.{a.name}", node.lineno
            yield mod, node.lineno


def _files(*packages: str) -> list[Path]:
    return sorted(p for pkg in packages for p in (ROOT / pkg).rglob("*.py"))


def _graph(*packages: str, typing_too: bool = False) -> dict[str, set[str]]:
    files = _files(*packages)
    known = {_module_name(p) for p in files}
    graph: dict[str, set[str]] = {m: set() for m in known}
    for p in files:
        src = _module_name(p)
        for mod, _ in _imports(p, typing_too=typing_too):
            # the innermost known module the name refers to (pkg.mod.attr → pkg.mod)
            target = mod
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != src and not src.startswith(target + "."):
                # a module importing its own package's __init__ is Python's normal start-up
                graph[src].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan)."""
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
        for w in sorted(graph.get(v, ())):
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package_of(module: str) -> str:
    """The package a module belongs to (a module directly in a top-level package: that one)."""
    path = ROOT / Path(*module.split("."))
    return module if path.is_dir() else module.rpartition(".")[0] or module


def test_surftrack_env_imports_nothing_from_agents_or_train() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line}: imports {mod}"
        for p in _files("surftrack_env")
        for mod, line in _imports(p)
        if mod.split(".")[0] in ("agents", "train")
    ]
    assert not bad, "surftrack_env must not import agents/ or train/:\n" + "\n".join(bad)


def test_tuners_import_no_training_package() -> None:
    bad = [
        f"{p.relative_to(ROOT)}:{line}: imports {mod}"
        for p in _files("surftrack_env/tuners", "surftrack_env/driver", "surftrack_env/devices")
        for mod, line in _imports(p)
        if mod.split(".")[0] in TRAIN_ONLY
    ]
    assert not bad, "the cell's code runs in a base install (no [train] extra):\n" + "\n".join(bad)


def test_no_import_circle_between_modules() -> None:
    cycles = _cycles(_graph("surftrack_env", "agents"))
    assert not cycles, "import circles (module level and lazy imports): " + "; ".join(
        " ↔ ".join(c) for c in cycles
    )


def test_the_profiles_have_no_circle_even_for_the_type_checker() -> None:
    """The profiles' modules import one way even counting ``if TYPE_CHECKING:`` imports: each
    name lives in the module below those that use it (GeneratorConfig in generator_config, read
    by freeform and generator; io needs no Profile, geometry builds it), not behind an import
    that is never run or one inside a function."""
    cycles = _cycles(_graph("surftrack_env/profiles", typing_too=True))
    assert not cycles, "profiles circles (type-checking imports counted): " + "; ".join(
        " ↔ ".join(c) for c in cycles
    )
    lazy = [
        (p.name, mod)
        for p in _files("surftrack_env/profiles")
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for stmt in ast.walk(node)
        if isinstance(stmt, ast.ImportFrom) and stmt.level
        for mod in [stmt.module]
    ]
    assert not lazy, f"lazy imports of a sibling module inside functions: {lazy}"


def test_the_graph_counts_type_checking_imports_when_asked(tmp_path) -> None:
    f = tmp_path / "m.py"
    f.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .x import y\n")
    assert [m for m, _ in _imports(f, "pkg.m")] == ["typing.TYPE_CHECKING", "typing"]
    assert "pkg.x" in [m for m, _ in _imports(f, "pkg.m", typing_too=True)]


def test_no_import_circle_between_packages() -> None:
    graph = _graph("surftrack_env", "agents")
    pkgs: dict[str, set[str]] = {}
    for src, targets in graph.items():
        a = _package_of(src)
        pkgs.setdefault(a, set())
        for t in targets:
            b = _package_of(t)
            # a package's own __init__ re-exporting its modules is not a circle between packages
            if b != a and not a.startswith(b + ".") and not b.startswith(a + "."):
                pkgs[a].add(b)
    cycles = _cycles(pkgs)
    assert not cycles, "package-level import circles: " + "; ".join(" ↔ ".join(c) for c in cycles)


def test_the_graph_walk_sees_lazy_and_relative_imports(tmp_path) -> None:
    """The checks above would pass vacuously if the walk missed imports: it does not."""
    g = _graph("surftrack_env")
    assert "surftrack_env.tuners" in g["surftrack_env.driver.cli"]  # a relative import
    f = tmp_path / "m.py"
    f.write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import w\n"
        "def f():\n    from ..x import y\n    import agents.z\n"
    )
    got = {m for m, _ in _imports(f, "p.q.m")}
    assert got == {"typing", "typing.TYPE_CHECKING", "p.x", "p.x.y", "agents.z"}
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
