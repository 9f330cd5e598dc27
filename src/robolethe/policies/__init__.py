"""The shipped policy presets: ``none`` and ``table1-1`` … ``table1-16`` (TOML files here).

Reading a preset's text needs nothing but the standard library, so ``robolethe policy
list`` starts without NumPy; :meth:`robolethe.Policy.preset` parses and validates them.
"""

from __future__ import annotations

import tomllib
from importlib import resources


def preset_names() -> list[str]:
    """Names of the shipped presets, ``none`` first, Table I rows in order."""
    folder = resources.files(__name__)
    names = [p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")]

    def order(name: str) -> tuple[int, int, str]:
        if name == "none":
            return (0, 0, name)
        if name.startswith("table1-") and name[7:].isdigit():
            return (1, int(name[7:]), name)
        return (2, 0, name)

    return sorted(names, key=order)


def preset_text(name: str) -> str:
    """The TOML of a shipped preset (the caller checks ``name`` against :func:`preset_names`)."""
    return (resources.files(__name__) / f"{name}.toml").read_text("utf-8")


def preset_description(name: str) -> str:
    """A preset's ``description`` line, read without building its filters."""
    doc = tomllib.loads(preset_text(name))
    return str(doc.get("description", ""))
