"""The project's import graph, read from the source with `ast`: every import of every module of the
packages, at module level and inside functions alike (a function-local import is still a dependency,
and hiding a cycle inside a function does not remove it). No cycle anywhere; and the direction of
docs/ARCHITECTURE.md: the autopilot and the simulator never import each other, the link knows neither,
the tool layer is imported by nobody."""
import ast
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("autopilot", "groundstation", "taipan", "taipan_link", "taipan_sitl")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for package in PACKAGES for p in (ROOT / package).rglob("*.py")}


def imported_modules(name: str, path: Path) -> set[str]:
    """The project modules `name` imports (`from a import b` is a.b when that is a module, else a)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                       for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:   # `import a.b.c` of a project module, or a submodule's parent
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


class _ImportGraph(Mapping):
    """Module -> the project modules it imports, each module's source read when it is first asked for:
    collecting the suite asks for a few (test_architecture_doc's parameters), so a worker that runs none
    of the tests of the whole graph does not parse every module (0.5 s of each worker's collection)."""

    def __init__(self):
        self._read: dict[str, set[str]] = {}

    def __getitem__(self, name: str) -> set[str]:
        if name not in self._read:
            self._read[name] = imported_modules(name, MODULES[name])
        return self._read[name]

    def __iter__(self) -> Iterator[str]:
        return iter(MODULES)

    def __len__(self) -> int:
        return len(MODULES)


GRAPH = _ImportGraph()


def find_cycle(graph: Mapping[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as the list of its modules (first repeated last), or None."""
    state: dict[str, str] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_graph_is_read_from_the_source():
    # A parser that found nothing would pass every test below: check edges the code is known to have.
    assert len(MODULES) > 40
    assert "taipan.launch.runs" in GRAPH["taipan.launch.run_cmd"] and "taipan_link.endpoint.identity" in GRAPH["taipan.replay.replay_report"]
    assert "taipan_sitl.files.vehicle" in GRAPH["taipan_sitl.run_record"]


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle():
    assert find_cycle(GRAPH) is None


FORBIDDEN = {   # package -> what it must never import (docs/ARCHITECTURE.md, "the direction of imports")
    "autopilot": ("taipan_sitl", "taipan", "groundstation"),
    "taipan_sitl": ("autopilot", "taipan", "groundstation"),
    "taipan_link": ("autopilot", "taipan_sitl", "taipan", "groundstation"),
    "groundstation": ("autopilot", "taipan_sitl", "taipan"),
}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_import_direction(package):
    wrong = sorted(f"{name} -> {target}" for name, targets in GRAPH.items() if name.split(".")[0] == package
                   for target in targets if target.split(".")[0] in FORBIDDEN[package])
    assert wrong == []


# Whole sub-packages, so that a module added to one is held to it too; and two modules beside them.
MAVLINK_FREE = sorted(name for name in MODULES if name.startswith((
    "autopilot.laws.", "autopilot.estimation.", "taipan_sitl.dynamics.", "taipan_sitl.batch.",
    "taipan_sitl.validation.")) or name in ("autopilot.mission", "taipan_sitl.files.vehicle"))


@pytest.mark.parametrize("module", MAVLINK_FREE)
def test_the_laws_and_the_model_know_no_mavlink(module):
    source = MODULES[module].read_text(encoding="utf-8")
    assert not {t for t in GRAPH[module] if t.startswith("taipan_link")} and "pymavlink" not in source
