"""The structure the docs promise: every import goes down a floor of the house (FLOORS),
no import circles, the README's example runs, the architecture's layout names every package."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "robolethe"


#: The house, bottom floor first: a module may import its own room's modules and those of
#: rooms on lower floors, never one on its floor or above (lazy imports inside functions
#: count too). A room is a package, a module at the top of ``robolethe`` or, where a package
#: spans floors, one of its modules: the offline mechanisms' parameters are read by the
#: policy loader, the offline pass (sleep, eviction, demotion) reads policies.
FLOORS: list[list[str]] = [
    ["errors", "paths", "geometry", "machine", "policies", "units"],
    ["ids", "budget", "cli_util", "extras", "outputs"],
    ["snapshot"],
    ["timeline"],
    ["filters"],
    ["offline.decay", "offline.encoding", "offline.latent", "offline.tiers", "store",
     "io.errors"],
    # the bag layer's topic metadata and the TF tree it kept, which recall's last-seen reads
    ["policy", "episode", "offline.value", "io.meta"],
    ["working", "encoders", "io.tf"],
    ["memory", "recall"],
    ["offline"],
    ["feed"],
    ["io", "sim", "server"],
    ["judge", "fleet", "testing", "ros"],
    ["eval"],
    ["viewer", "demo"],
    # the command line, and the package's own facade (robolethe/__init__.py: lazy names)
    ["cli_core", "cli", "robolethe"],
]
FLOOR = {room: i for i, rooms in enumerate(FLOORS) for room in rooms}


def _module_of(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    return ".".join(rel.parts).removesuffix(".__init__")


def _is_module(name: str) -> bool:
    base = SRC.parent / name.replace(".", "/")
    return (base.with_suffix(".py").is_file() or base.with_suffix(".pyi").is_file()  # a C module
            or (base / "__init__.py").is_file())


def _imports(path: Path) -> set[str]:
    """Every robolethe module a file imports, at any depth (lazy imports included);
    ``from P import N`` counts as importing ``P.N`` where that is a module, else ``P``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                out.add(sub if _is_module(sub) else node.module)
        elif isinstance(node, ast.Import):
            # a bare `import robolethe` (for __version__) loads nothing more than any
            # import of the package does; its lazy names are `from robolethe import N`
            out.update(a.name for a in node.names if a.name != "robolethe")
    return {m for m in out if m == "robolethe" or m.startswith("robolethe.")}


def _room(module: str) -> str:
    parts = module.split(".")[1:]
    if not parts:
        return "robolethe"
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in FLOOR:
            return name
    raise AssertionError(f"{module} is in no room of FLOORS: add it")


def _graph() -> dict[str, set[str]]:
    return {_module_of(p): _imports(p) for p in sorted(SRC.rglob("*.py"))
            if "__pycache__" not in p.parts}


def test_every_module_is_in_a_room() -> None:
    for module in _graph():
        _room(module)  # raises naming the module
    rooms = {p.stem if p.suffix == ".py" else p.name for p in SRC.iterdir()
             if p.suffix == ".py" or (p / "__init__.py").is_file()} - {"__init__"}
    assert not rooms - set(FLOOR), f"not in FLOORS: {sorted(rooms - set(FLOOR))}"


def test_imports_only_go_down() -> None:
    bad = []
    for module, imported in _graph().items():
        room = _room(module)
        for target in sorted(imported):
            other = _room(target)
            if other != room and FLOOR[other] >= FLOOR[room]:
                bad.append(f"{module} ({room}, floor {FLOOR[room]}) imports {target} "
                           f"({other}, floor {FLOOR[other]})")
    assert not bad, "imports that do not go down:\n" + "\n".join(bad)


def test_no_import_circles() -> None:
    """No two modules import each other, directly or around a circle (a package's
    ``__init__`` counts as the package)."""
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in graph:
                continue
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            part = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                part.append(top)
                if top == node:
                    break
            if len(part) > 1:
                circles.append(sorted(part))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    assert not circles, f"import circles: {circles}"


def test_the_readme_python_example_runs_unchanged(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"## Using it from Python\s+```python\n(.*?)```", text, re.S)
    assert block is not None, "the README lost its Python example"
    code = block.group(1).replace("        ...\n", "        frames_seen += 1\n")
    monkeypatch.chdir(tmp_path)
    # Self-contained: it defines every name it uses (nothing injected but the counter).
    scope: dict[str, object] = {"frames_seen": 0}
    exec(compile(code, "README.md", "exec"), scope)  # noqa: S102 - our own documentation
    assert scope["frames_seen"] == 1
    assert (tmp_path / "robot.ltm").exists()


def test_the_architecture_layout_names_every_package() -> None:
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    layout = text[text.index("## Layout"):]
    packages = sorted(p.name for p in SRC.iterdir()
                      if p.is_dir() and (p / "__init__.py").exists())
    missing = [p for p in packages if f"{p}/" not in layout]
    assert not missing, f"docs/ARCHITECTURE.md's layout lacks {missing}"
