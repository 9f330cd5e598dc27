"""The structure the docs promise: layering of imports, the README's example, the layout."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "robolethe"


def _imports(path: Path) -> set[str]:
    """Every robolethe module a file imports, at any depth (lazy imports included)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return {m for m in out if m.startswith("robolethe")}


@pytest.mark.parametrize(("package", "forbidden"), [
    # The store knows no encoder (it is given a decoder), no evaluation, no tools above it.
    ("store", ("robolethe.encoders", "robolethe.eval", "robolethe.sim", "robolethe.io",
               "robolethe.server", "robolethe.memory", "robolethe.sleep", "robolethe.cli")),
    # Filters are the paper's equations: no storage, no memory, no tools.
    ("filters", ("robolethe.store", "robolethe.memory", "robolethe.sleep", "robolethe.eval",
                 "robolethe.encoders", "robolethe.io", "robolethe.server", "robolethe.sim")),
])
def test_layers_do_not_reach_up(package: str, forbidden: tuple[str, ...]) -> None:
    for path in sorted((SRC / package).glob("*.py")):
        bad = sorted(m for m in _imports(path) if m.startswith(forbidden))
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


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


def test_the_readme_layout_names_every_package() -> None:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = text[text.index("## Layout"):]
    packages = sorted(p.name for p in SRC.iterdir()
                      if p.is_dir() and (p / "__init__.py").exists())
    missing = [p for p in packages if f"{p}/" not in layout]
    assert not missing, f"README layout lacks {missing}"
    architecture = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    modules = sorted(str(p.relative_to(SRC)) for p in SRC.rglob("*.py")
                     if p.name != "__init__.py" and "__pycache__" not in p.parts)
    undocumented = [m for m in modules
                    if not re.search(rf"\b{re.escape(Path(m).stem)}\b", architecture)]
    assert not undocumented, f"docs/ARCHITECTURE.md does not mention {undocumented}"
