"""Sizes for people, in one unit system everywhere: decimal (powers of 1000), as disks are
sold and as policies write them (``bytes = "20 GB"`` is 20·10⁹ bytes)."""

from __future__ import annotations

__all__ = ["format_size"]


def format_size(n: float) -> str:
    """``1500000`` → ``"1.5 MB"``; ``512`` → ``"512 B"``; three significant digits, units
    ``B kB MB GB TB`` (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.0f} TB" if abs(n) >= 1000 else f"{n:.3g} TB"
