"""The package's layers (docs/architecture.md): every import, lazy ones included, runs downwards
from the command line to the helpers, modules of one layer never import each other's rooms, no two
modules of the rooms import each other, however indirectly, and torch stays in agents/.

The package's own `__init__` is the one exception, and not a room: Python runs it before any
submodule, and it chooses the GL backend, then registers the gymnasium ids (reading the task
registry). An `import mjdrive` inside a room asks for that side effect or for `__version__`, so
the graph leaves it out."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# lowest first; rooms on one line are peers
LAYERS = [("utils",), ("sim",), ("rules",), ("tasks",), ("data", "actors", "viz", "gym"), ("agents",), ("bench",),
          ("cli",)]
RANK = {room: k for k, rooms in enumerate(LAYERS) for room in rooms}
FOLDERS = {"mjdrive": ROOT / "mjdrive", "mjdrive.tasks": ROOT / "tasks", "mjdrive.agents": ROOT / "agents"}


def _modules() -> dict[str, Path]:
    found = {}
    for package, folder in FOLDERS.items():
        for path in folder.rglob("*.py"):
            parts = path.relative_to(folder).with_suffix("").parts
            name = ".".join((package, *parts)).removesuffix(".__init__")
            if package == "mjdrive" and parts[0] in ("tasks", "agents"):
                continue
            found[name] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The mjdrive modules `name` imports anywhere in its body (a `from X import y` of a module y counts as X.y)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] + ([base] if base else []))
            out |= {f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names}
    return {m for m in out if m in MODULES and m not in (name, "mjdrive")}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def room(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else None  # None: the package itself (GL backend, gymnasium ids)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if room(n)))
def test_imports_run_downwards(name):
    mine = room(name)
    upward = [m for m in GRAPH[name] if room(m) and room(m) != mine and RANK[room(m)] >= RANK[mine]]
    assert not upward, f"{name} ({mine}, layer {RANK[mine]}) imports {upward}: move the shared part down a layer"


def test_no_two_modules_import_each_other():
    def reach(start):
        seen, todo = set(), [start]
        while todo:
            for m in GRAPH[todo.pop()] - seen:
                seen.add(m)
                todo.append(m)
        return seen

    cycles = sorted({tuple(sorted((a, b))) for a in GRAPH for b in GRAPH[a] if room(a) and room(b) and a in reach(b)})
    assert not cycles, f"modules that import each other (directly or through others): {cycles}"


def test_every_room_is_a_layer_and_the_simulator_imports_only_helpers():
    assert {room(n) for n in MODULES if room(n)} == set(RANK)
    sim = {m for n in MODULES if room(n) == "sim" for m in GRAPH[n]}
    assert {room(m) for m in sim} <= {"sim", "utils"}


def test_only_the_learners_import_torch():
    """`import mjdrive` and everything below the learners run without torch; the benchmark and the
    command line reach it only through mjdrive.agents."""
    def imports_torch(path):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            if any(n == "torch" or n.startswith("torch.") for n in names):
                return True
        return False

    assert [n for n, p in MODULES.items() if room(n) != "agents" and imports_torch(p)] == []
