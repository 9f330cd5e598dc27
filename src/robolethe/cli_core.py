"""Core CLI commands: info, query, policy, demo."""

from __future__ import annotations

COMMANDS: list = []
