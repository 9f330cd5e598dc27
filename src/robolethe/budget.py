"""Storage budgets: what a robot owner says ("this robot may use 20 GB"), typed and checked.

A policy may carry a ``[budget]`` table for the whole memory and a ``[rule.budget]`` table per
rule (the most specific rule's budget applies to an entity, as for its filters)::

    [budget]                      # the whole memory
    bytes = "20 GB"               # or a share of the raw data: "1%"
    protect_recent = "10 min"

    [[rule]]
    match = "Vision"
    [rule.budget]
    bytes = "15 GiB"              # shared by the entities this rule matches
    bytes_per_hour = "50 MB"      # the online stage's rate (adaptive similarity follows it)
    floor = "200 MB"              # no entity of the rule is pushed below this (or a share: 0.1)
    protect_recent = "5 min"      # the newest snapshots are never forgotten by the budget

Sizes are a number of bytes or a text with a unit: decimal ``B kB KB MB GB TB`` (powers of
1000) or binary ``KiB MiB GiB TiB`` (powers of 1024). Durations are seconds or a text with
``ms s min h d``. Rates are per hour of the data's time. ``bytes = "1%"`` is a share of the raw
data's bytes: what the memory would store had it kept everything, estimated from what it
was offered (uncompressed) and the compression its stored snapshots achieve.

This module only parses and checks; the online controller lives in
:mod:`robolethe.filters.adaptive` and the offline eviction in :mod:`robolethe.evict` (see
``docs/ARCHITECTURE.md`` §Budgets).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from robolethe.errors import PolicyError

_SIZE_UNITS = {
    "b": 1, "kb": 1000, "mb": 1000**2, "gb": 1000**3, "tb": 1000**4,
    "kib": 1024, "mib": 1024**2, "gib": 1024**3, "tib": 1024**4,
}
_TIME_UNITS = {"ms": 1e-3, "s": 1.0, "sec": 1.0, "min": 60.0, "h": 3600.0, "d": 86400.0}
_QUANTITY = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([A-Za-z]*)\s*$")

#: Keys of a budget table and what each means, for error messages and ``policy show``.
KEYS = {
    "bytes": "stored bytes allowed (whole memory, or the entities a rule matches), or a share "
             "of the raw data such as \"1%\"",
    "bytes_per_hour": "stored bytes per hour of data the online stage may keep",
    "snapshots_per_hour": "snapshots per hour of data the online stage may keep",
    "protect_recent": "the newest stretch of data the budget never forgets",
    "floor": "per-entity minimum: bytes, or a share (0-1) of the rule's bytes",
    "fill": "with a share budget (\"1%\"): the online stage keeps this many times the share "
            "(default 1) and sleep evicts the least valuable down to the budget",
}


def parse_size(value: Any, what: str) -> int:
    """A byte count from ``1000``, ``"20 GB"`` or ``"500 MiB"``.

    Raises:
        PolicyError: naming ``what``, for a negative, non-finite, unitless-fractional or
            unknown-unit value.
    """
    number, unit = _quantity(value, what, "a size such as 500 MiB or 20 GB")
    factor = _SIZE_UNITS.get(unit.lower() if unit else "b")
    if factor is None:
        raise PolicyError(f"{what}: unknown size unit {unit!r} in {value!r} (use B, kB, MB, GB, "
                          "TB or KiB, MiB, GiB, TiB)")
    size = number * factor
    if not size.is_integer() and factor == 1:
        raise PolicyError(f"{what}: {value!r} is not a whole number of bytes")
    return int(round(size))


def parse_duration(value: Any, what: str) -> float:
    """Seconds from ``90``, ``"90 s"``, ``"10 min"``, ``"2 h"`` or ``"1 d"``.

    Raises:
        PolicyError: naming ``what``, for a negative, non-finite or unknown-unit value.
    """
    number, unit = _quantity(value, what, "a duration such as 30 s, 10 min or 2 h")
    factor = _TIME_UNITS.get(unit.lower() if unit else "s")
    if factor is None:
        raise PolicyError(f"{what}: unknown time unit {unit!r} in {value!r} (use ms, s, min, h "
                          "or d)")
    return number * factor


def parse_percent(value: Any, what: str) -> float:
    """A share in (0, 1] from ``"1%"`` or ``"0.25 %"``.

    Raises:
        PolicyError: naming ``what``, for anything else.
    """
    text = str(value).strip()
    number, unit = _quantity(text[:-1] if text.endswith("%") else text, what,
                             "a percentage such as 1%")
    if unit or not text.endswith("%") or not 0 < number <= 100:
        raise PolicyError(f"{what}: must be a percentage in (0, 100], got {value!r}")
    return number / 100.0


def _quantity(value: Any, what: str, example: str) -> tuple[float, str]:
    if isinstance(value, bool):
        raise PolicyError(f"{what}: must be {example}, got {value!r}")
    if isinstance(value, (int, float)):
        number, unit = float(value), ""
    elif isinstance(value, str):
        m = _QUANTITY.match(value)
        if m is None:
            raise PolicyError(f"{what}: must be {example}, got {value!r}")
        number, unit = float(m.group(1)), m.group(2)
    else:
        raise PolicyError(f"{what}: must be {example}, got {value!r}")
    if not math.isfinite(number) or number < 0:
        raise PolicyError(f"{what}: must be finite and not negative ({example}), got {value!r}")
    return number, unit


@dataclass(frozen=True)
class Budget:
    """One budget table, parsed. Every field is optional; ``None`` means "no limit".

    Attributes:
        bytes: stored bytes allowed for the entities it covers (``sleep`` evicts to fit).
        bytes_share: ... or that budget as a share of the raw data's bytes (``"1%"``).
        bytes_per_hour: stored bytes per hour of data time the online stage may keep.
        snapshots_per_hour: snapshots per hour of data time the online stage may keep.
        protect_recent_s: seconds of the newest data (per entity) never evicted.
        floor_bytes: per-entity minimum kept under eviction, in bytes ...
        floor_share: ... or as a share of ``bytes`` (at most one of the two is set).
        fill: with ``bytes_share``, the online stage keeps ``fill × bytes_share`` of the
            snapshots offered (adaptive similarity with ``d_min = "auto"``), so that a sleep
            has more to choose from than it may keep (``fill = 4``: keep 4 %, then evict by
            value down to 1 %). Between sleeps the memory holds up to about ``fill`` times
            its budget; after each sleep it fits.
    """

    bytes: int | None = None
    bytes_share: float | None = None
    bytes_per_hour: int | None = None
    snapshots_per_hour: float | None = None
    protect_recent_s: float = 0.0
    floor_bytes: int | None = None
    floor_share: float | None = None
    fill: float = 1.0

    def __post_init__(self) -> None:
        if self.bytes is not None and self.bytes < 1:
            raise ValueError(f"a byte budget must be at least 1 byte, got {self.bytes}")
        if self.bytes is not None and self.bytes_share is not None:
            raise ValueError("give the byte budget in bytes or as a share, not both")
        if self.bytes_share is not None and not 0 < self.bytes_share <= 1:
            raise ValueError(f"a byte budget share must be in (0, 100 %], got {self.bytes_share}")
        if self.bytes_per_hour is not None and self.bytes_per_hour < 1:
            raise ValueError(f"bytes_per_hour must be at least 1, got {self.bytes_per_hour}")
        if self.snapshots_per_hour is not None and not (
                math.isfinite(self.snapshots_per_hour) and self.snapshots_per_hour > 0):
            raise ValueError(f"snapshots_per_hour must be > 0, got {self.snapshots_per_hour}")
        if not (math.isfinite(self.protect_recent_s) and self.protect_recent_s >= 0):
            raise ValueError(f"protect_recent must be >= 0 s, got {self.protect_recent_s}")
        if self.floor_bytes is not None and self.floor_share is not None:
            raise ValueError("give a floor in bytes or as a share, not both")
        if self.floor_share is not None and not 0 <= self.floor_share <= 1:
            raise ValueError(f"a floor share must be in [0, 1], got {self.floor_share}")
        if isinstance(self.fill, bool) or not (math.isfinite(self.fill) and self.fill >= 1):
            raise ValueError(f"fill must be a number >= 1, got {self.fill!r}")
        if self.fill != 1 and self.bytes_share is None:
            raise ValueError("fill needs a byte budget given as a share (bytes = \"1%\"): it "
                             "multiplies that share for the online stage")
        if (self.floor_bytes is not None and self.bytes is not None
                and self.floor_bytes > self.bytes):
            raise ValueError(f"the floor ({self.floor_bytes} bytes) is above the budget "
                             f"({self.bytes} bytes)")

    @property
    def has_rate(self) -> bool:
        """Whether the online stage has a rate to follow."""
        return self.bytes_per_hour is not None or self.snapshots_per_hour is not None

    @property
    def online_share(self) -> float | None:
        """The share of offered snapshots the online stage keeps: ``fill × bytes_share``
        (at most 1), or ``None`` without a share budget."""
        if self.bytes_share is None:
            return None
        return min(1.0, self.fill * self.bytes_share)

    @property
    def is_empty(self) -> bool:
        return self == Budget()

    def floor_for(self, share_of: int | None = None) -> int:
        """The per-entity floor in bytes (a share is taken of ``share_of``, default
        :attr:`bytes`); 0 without a floor."""
        if self.floor_bytes is not None:
            return self.floor_bytes
        if self.floor_share is not None:
            base = share_of if share_of is not None else self.bytes
            return int(self.floor_share * base) if base is not None else 0
        return 0

    @classmethod
    def from_table(cls, doc: Any, where: str) -> Budget:
        """Parse a ``[budget]`` / ``[rule.budget]`` table.

        Raises:
            PolicyError: naming ``where`` and the key, for an unknown key or a bad value.
        """
        if not isinstance(doc, Mapping):
            raise PolicyError(f"{where}: `budget` must be a table")
        unknown = sorted(set(doc) - set(KEYS))
        if unknown:
            raise PolicyError(f"{where}: unknown keys {unknown} (allowed: "
                              f"{', '.join(sorted(KEYS))})")
        kw: dict[str, Any] = {}
        if "bytes" in doc:
            v = doc["bytes"]
            if isinstance(v, str) and v.strip().endswith("%"):
                kw["bytes_share"] = parse_percent(v, f"{where}: `bytes`")
            else:
                kw["bytes"] = parse_size(v, f"{where}: `bytes`")
        if "bytes_per_hour" in doc:
            kw["bytes_per_hour"] = parse_size(doc["bytes_per_hour"], f"{where}: `bytes_per_hour`")
        if "snapshots_per_hour" in doc:
            v = doc["snapshots_per_hour"]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise PolicyError(f"{where}: `snapshots_per_hour` must be a number, got {v!r}")
            kw["snapshots_per_hour"] = float(v)
        if "protect_recent" in doc:
            kw["protect_recent_s"] = parse_duration(doc["protect_recent"],
                                                    f"{where}: `protect_recent`")
        if "floor" in doc:
            v = doc["floor"]
            if isinstance(v, float) and 0 <= v <= 1:
                kw["floor_share"] = v
            else:
                kw["floor_bytes"] = parse_size(v, f"{where}: `floor`")
        if "fill" in doc:
            v = doc["fill"]
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise PolicyError(f"{where}: `fill` must be a number >= 1, got {v!r}")
            kw["fill"] = float(v)
        try:
            return cls(**kw)
        except ValueError as err:
            raise PolicyError(f"{where}: {err}") from err

    def describe(self) -> str:
        """The budget in words, for ``policy show`` and ``info``."""
        parts = []
        if self.bytes is not None:
            parts.append(f"at most {format_size(self.bytes)} stored")
        if self.bytes_share is not None:
            parts.append(f"at most {self.bytes_share:.3g} of the raw data's bytes stored "
                         f"({self.bytes_share * 100:.3g} %)")
        if self.bytes_per_hour is not None:
            parts.append(f"online at most {format_size(self.bytes_per_hour)} per hour of data")
        if self.snapshots_per_hour is not None:
            parts.append(f"online at most {self.snapshots_per_hour:g} snapshots per hour")
        if self.fill != 1 and self.online_share is not None:
            parts.append(f"online keeps {self.fill:g}× that ({self.online_share * 100:.3g} % "
                         "of the snapshots), sleep evicts by value down to it")
        if self.floor_bytes is not None:
            parts.append(f"no entity below {format_size(self.floor_bytes)}")
        if self.floor_share is not None:
            parts.append(f"no entity below {self.floor_share:.0%} of the budget")
        if self.protect_recent_s:
            parts.append(f"the newest {self.protect_recent_s:g} s never forgotten")
        return "; ".join(parts) if parts else "no budget"


def format_size(n: float) -> str:
    """``1500000`` → ``"1.5 MB"`` (decimal units, as disks are sold)."""
    for unit in ("B", "kB", "MB", "GB"):
        if abs(n) < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} TB"
