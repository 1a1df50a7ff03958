"""Check the import floors of ``robots``, ``bus`` and ``supervisor`` (ARCHITECTURE.md).

Every module belongs to the floor of its package (the folder it is in). A module may
import modules of its own floor or of a floor below, never one above; the import graph
is acyclic at module level and at package level; pure modules import no zenoh, no
MCAP, no process or socket machinery and nothing of the project that is not pure.
Reads the sources with ``ast`` (imports inside functions count too); runs nothing.

Run as ``python tests/check_floors.py``: prints every violation and exits 1, or prints
the floors and exits 0.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["FLOORS", "PURE_MODULES", "PURE_PACKAGES", "Violation", "check", "main"]

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("robots", "bus", "supervisor")

FLOORS: dict[str, int] = {
    "robots": 1,              # pure: math, rules, the scenario, the decision
    "bus": 2,                 # the wire, keys, sessions, router
    "bus.recording": 2,       # MCAP: writer, reader, integrity, copier, recorder, replay
    "robots.node": 3,         # the robot process
    "supervisor.offline": 4,  # offline log tools
    "supervisor.live": 5,     # launcher, supervisor process, validation, shapes, commands
    "supervisor": 6,          # the command line
}
"""Floor of each package (a folder with ``__init__.py``); lower floors never import higher."""

PURE_PACKAGES = ("robots",)
"""Packages whose own modules are all pure (subpackages are not included)."""
PURE_MODULES = (
    "bus.endpoints",
    "bus.impairment",
    "bus.keys",
    "bus.messages",
    "supervisor.live.policy",
    "supervisor.live.shapes",
    "supervisor.live.validation",
    "supervisor.offline.analysis",
    "supervisor.offline.ideal",
    "supervisor.offline.latency",
    "supervisor.offline.series",
)
"""Pure modules that live beside process code in their package."""
IMPURE_LIBRARIES = ("zenoh", "mcap", "socket", "subprocess", "threading", "signal",
                    "multiprocessing", "matplotlib")


@dataclass(frozen=True)
class Violation:
    module: str
    imported: str
    why: str

    def __str__(self) -> str:
        return f"{self.module} imports {self.imported}: {self.why}"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    """Every module of the project by dotted name."""
    found: dict[str, Path] = {}
    for top in PROJECT:
        for path in sorted((ROOT / top).rglob("*.py")):
            found[_module_name(path)] = path
    return found


def package_of(module: str, known: dict[str, Path]) -> str:
    """The package a module is in: itself for a package's ``__init__``."""
    if known.get(module, Path()).name == "__init__.py":
        return module
    return module.rpartition(".")[0] or module


def _imports(path: Path, module: str, known: dict[str, Path]) -> Iterator[str]:
    """Dotted names imported by ``path``: project modules resolved, libraries as named."""
    tree = ast.parse(path.read_text(), str(path))
    package = package_of(module, known)
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            # ``from pkg import mod`` imports the module ``pkg.mod`` where one exists.
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                     for a in node.names]
        yield from names


def _project_module(name: str, known: dict[str, Path]) -> str | None:
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _floor(module: str, known: dict[str, Path]) -> int:
    return FLOORS[package_of(module, known)]


def is_pure(module: str, known: dict[str, Path]) -> bool:
    return package_of(module, known) in PURE_PACKAGES or module in PURE_MODULES


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component of more than one node."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def check() -> list[Violation]:
    known = modules()
    problems: list[Violation] = []
    module_graph: dict[str, set[str]] = {m: set() for m in known}
    package_graph: dict[str, set[str]] = {}
    for module, path in known.items():
        package = package_of(module, known)
        if package not in FLOORS:
            problems.append(Violation(module, "-", f"package {package} has no floor"))
            continue
        for name in _imports(path, module, known):
            if name.split(".")[0] in IMPURE_LIBRARIES and is_pure(module, known):
                problems.append(Violation(module, name, "a pure module imports I/O"))
            target = _project_module(name, known)
            if target is None or target == module:
                continue
            if package_of(target, known) not in FLOORS:
                continue
            if target != package:  # a module may import its own package's __init__
                module_graph[module].add(target)
            target_package = package_of(target, known)
            if target_package != package:
                package_graph.setdefault(package, set()).add(target_package)
            if _floor(target, known) > _floor(module, known):
                problems.append(Violation(
                    module, target, f"floor {_floor(module, known)} imports floor "
                    f"{_floor(target, known)} (runs back up)"))
            if is_pure(module, known) and not is_pure(target, known):
                problems.append(Violation(module, target, "a pure module imports one that "
                                                          "is not pure"))
    for cycle in _cycles(module_graph):
        problems.append(Violation(cycle[0], " -> ".join(cycle), "module import cycle"))
    for cycle in _cycles(package_graph):
        problems.append(Violation(cycle[0], " -> ".join(cycle), "package import cycle"))
    return problems


def main() -> int:
    problems = check()
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print(f"{len(problems)} import-floor violations", file=sys.stderr)
        return 1
    for package, floor in sorted(FLOORS.items(), key=lambda item: -item[1]):
        print(f"floor {floor}: {package}")
    print("imports: no cycle, no floor imports a higher one, pure modules import no I/O")
    return 0


if __name__ == "__main__":
    sys.exit(main())
