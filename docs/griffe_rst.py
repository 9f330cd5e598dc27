"""A griffe extension for the API reference (mkdocs.yml): the docstrings' reStructuredText
roles (``:class:`~robolethe.policy.Policy```, ``:func:`sleep```) shown as Markdown code
(`Policy`, `sleep`). Double-backtick literals are Markdown code spans already."""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|attr|data|exc|obj|const|ref):`([^`]+)`")


def _code(match: re.Match[str]) -> str:
    target = match.group(1).strip()
    titled = re.fullmatch(r"(.+?)\s*<(.+)>", target)
    if titled:  # :func:`the title <a.b.c>`
        return f"`{titled.group(1)}`"
    if target.startswith("~"):  # :class:`~a.b.C`: the last name only
        target = target[1:].rsplit(".", 1)[-1]
    return f"`{target}`"


class ReSTRoles(griffe.Extension):
    """Rewrite reST cross-reference roles in every docstring as Markdown code spans."""

    def on_instance(self, *, node: Any, obj: griffe.Object, agent: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_code, obj.docstring.value)
