"""The API reference (mkdocs.yml, docs/api/): every public name of ``robolethe`` has its
entry, and no entry is private. ``make docs`` builds it in strict mode (a broken reference
fails); this test keeps the pages in step with ``robolethe.__all__`` without building."""

from __future__ import annotations

import re
from pathlib import Path

import robolethe

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _entries() -> set[str]:
    found = set()
    for page in (DOCS / "api").glob("*.md"):
        found |= set(re.findall(r"^::: ([\w.]+)$", page.read_text(encoding="utf-8"), re.M))
    return found


def test_every_public_name_has_an_entry_and_none_is_private() -> None:
    entries = _entries()
    for name in robolethe.__all__:
        obj = getattr(robolethe, name)
        module = obj.__module__
        if module == "robolethe.server.client":  # connect, re-exported by the package
            assert f"robolethe.server.client.{name}" in entries, name
        elif name == "open_ltm":
            assert "robolethe.open_ltm" in entries
        else:
            assert f"{module}.{obj.__qualname__}" in entries, name
    for must in ("robolethe.offline.sleep.sleep", "robolethe.server.client.RemoteMemory",
                 "robolethe.fleet.store.FleetStore", "robolethe.fleet.query.FleetTimeline",
                 "robolethe.extras"):
        assert must in entries, must
    assert not [e for e in entries if any(part.startswith("_") for part in e.split("."))]


def test_the_recorder_page_shows_the_recorder_and_the_player() -> None:
    text = (DOCS / "api" / "recorder.md").read_text(encoding="utf-8")
    for name in ("robolethe.ros.recorder.Recorder", "robolethe.ros.player.play"):
        assert f"::: {name}" in text, name
    assert (Path(robolethe.__file__).parent / "ros" / "recorder.py").is_file()


def test_every_page_is_in_the_nav() -> None:
    config = (DOCS.parent / "mkdocs.yml").read_text(encoding="utf-8")
    pages = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert pages == set(re.findall(r":\s+([\w/]+\.md)$", config, re.M))


def test_every_documented_module_says_what_it_exports() -> None:
    """A module with documented names marks its public names with ``__all__``, and each
    documented name is in it: anything else in the module is internal."""
    import importlib

    for entry in sorted(_entries()):
        module_name, _, name = entry.rpartition(".")
        if module_name == "robolethe":  # the package's own lazy names (robolethe.__all__)
            continue
        try:
            importlib.import_module(entry)
            continue  # the entry is a module itself (robolethe.ros.dds)
        except ImportError:
            module = importlib.import_module(module_name)
        exported = getattr(module, "__all__", None)
        assert exported is not None, f"{module_name} documents {name} but has no __all__"
        assert name in exported, f"{entry} is documented but not in {module_name}.__all__"
