"""The shipped policy presets: ``none``, ``table1-1`` … ``table1-16`` and the budgets
``budget-1pct``, ``budget-0.1pct`` (TOML files here).

Reading a preset's text needs nothing but the standard library, so ``robolethe policy
list`` starts without NumPy; :meth:`robolethe.Policy.preset` parses and validates them.
"""

from __future__ import annotations

import tomllib
from importlib import resources


def preset_names() -> list[str]:
    """Names of the shipped presets: ``none`` first, Table I rows in order, then the budget
    presets from the largest share to the smallest, then any others by name."""
    folder = resources.files(__name__)
    names = [p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")]

    def order(name: str) -> tuple[int, float, str]:
        if name == "none":
            return (0, 0, name)
        if name.startswith("table1-") and name[7:].isdigit():
            return (1, int(name[7:]), name)
        share = name[7:-3] if name.startswith("budget-") and name.endswith("pct") else ""
        if share.replace(".", "", 1).isdigit():
            return (2, -float(share), name)
        return (3, 0, name)

    return sorted(names, key=order)


def preset_text(name: str) -> str:
    """The TOML of a shipped preset (the caller checks ``name`` against :func:`preset_names`)."""
    return (resources.files(__name__) / f"{name}.toml").read_text("utf-8")


def preset_description(name: str) -> str:
    """A preset's ``description`` line, read without building its filters."""
    doc = tomllib.loads(preset_text(name))
    return str(doc.get("description", ""))
