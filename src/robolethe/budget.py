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

Every value must fit what the memory holds: sizes (``bytes``, ``bytes_per_hour``, ``floor``)
at most 2**63 − 1 bytes (sizes are summed in signed 64-bit integers); durations at most
2**63 ns, about 292 years (they become integer ns beside the snapshot times, which lie in
[0, 2**63) ns); ``snapshots_per_hour`` from one snapshot in 2**63 ns to one per ns; a share
at least 2**-63.

This module only parses and checks; the online controller lives in
:mod:`robolethe.filters.adaptive` and the offline eviction in :mod:`robolethe.offline.evict` (see
``docs/ARCHITECTURE.md`` §Budgets).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from robolethe.errors import PolicyError
from robolethe.units import format_size

#: The longest duration a parameter may give, in ns: times are integer nanoseconds in
#: [0, 2**63) (the store's signed 64-bit INTEGERs), and a duration is converted to integer ns
#: and subtracted from or compared with such times (about 292 years).
MAX_NS = 2**63 - 1
#: The largest size in bytes: sizes are summed and compared in signed 64-bit integers.
MAX_SIZE = 2**63 - 1
#: Range of a ``snapshots_per_hour`` rate: from one snapshot in 2**63 ns (the whole span of
#: snapshot times; less keeps nothing after the first) to one per nanosecond (an entity's
#: times are distinct integer ns, so it is never offered more; more is no limit).
MIN_SNAPSHOTS_PER_HOUR = 3600e9 / MAX_NS
MAX_SNAPSHOTS_PER_HOUR = 3600e9
#: The smallest share (of the raw bytes, of the snapshots offered): 2**-63, one snapshot in as
#: many as an entity can hold (one per ns of [0, 2**63)).
MIN_SHARE = 2.0**-63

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
    "age_decay": "d of the eviction value's age weight ((T + Δ̄) / (age + Δ̄))^d: 0.5 "
                 "(the default) prefers the recent past, 0 weighs every age alike",
    "coverage": "a trace of every stretch of the past: each span of length max(s0, coverage "
                "× age) keeps at least one snapshot (0.1 means a tenth of its age; false: "
                "off); s0 is the shortest span that fits half of the entity's budget",
    "last_seen": "for camera frames: evict by the answers to \"where did I last see this?\" "
                 "a frame would change (its colours, placed by the robot's pose), places "
                 "within this many metres counting as one (the presets: 0.5; false or no "
                 "key: off)",
}

#: The most of an entity's part of its budget the coverage trace may take (the rest goes to
#: the value): the shortest span ``s0`` of :attr:`Budget.coverage` is chosen so that one
#: snapshot per span fits in this share.
COVERAGE_SHARE = 0.5
#: The largest ``coverage`` ratio (a span ten times its age: one span holds the whole past).
MAX_COVERAGE = 10.0
#: The largest ``last_seen`` place size (metres).
MAX_LAST_SEEN_M = 1000.0


def parse_size(value: Any, what: str) -> int:
    """A byte count from ``1000``, ``"20 GB"`` or ``"500 MiB"``, at most 2**63 − 1.

    Raises:
        PolicyError: naming ``what``, for a negative, non-finite, unitless-fractional,
            unknown-unit or too large value.
    """
    too_large = (f"{what}: must be at most {MAX_SIZE} bytes (2**63 − 1, what a size may "
                 f"hold), got {shown(value)}")
    if isinstance(value, int) and not isinstance(value, bool) and value > MAX_SIZE:
        raise PolicyError(too_large)  # exact, not through a float (which 10**400 overflows)
    number, unit = _quantity(value, what, "a size such as 500 MiB or 20 GB")
    if isinstance(value, int):
        return value
    factor = _SIZE_UNITS.get(unit.lower() if unit else "b")
    if factor is None:
        raise PolicyError(f"{what}: unknown size unit {unit!r} in {shown(value)} (use B, kB, "
                          "MB, GB, TB or KiB, MiB, GiB, TiB)")
    size = number * factor
    if not size < 2.0**63:  # then int(round(size)) <= MAX_SIZE
        raise PolicyError(too_large)
    if not size.is_integer() and factor == 1:
        raise PolicyError(f"{what}: {shown(value)} is not a whole number of bytes")
    return int(round(size))


def parse_duration(value: Any, what: str) -> float:
    """Seconds from ``90``, ``"90 s"``, ``"10 min"``, ``"2 h"`` or ``"1 d"``, at most 2**63 ns
    (about 292 years: a duration is converted to integer ns and set against snapshot times,
    which lie in [0, 2**63) ns).

    Raises:
        PolicyError: naming ``what``, for a negative, non-finite, unknown-unit or too long
            value.
    """
    number, unit = _quantity(value, what, "a duration such as 30 s, 10 min or 2 h")
    factor = _TIME_UNITS.get(unit.lower() if unit else "s")
    if factor is None:
        raise PolicyError(f"{what}: unknown time unit {unit!r} in {shown(value)} (use ms, s, "
                          "min, h or d)")
    seconds = number * factor
    if not seconds * 1e9 < 2.0**63:  # then round(seconds * 1e9) <= 2**63 − 1
        raise PolicyError(f"{what}: must be at most 9.223e+09 s (2**63 ns, about 292 years), "
                          f"got {shown(value)}")
    return seconds


def parse_percent(value: Any, what: str) -> float:
    """A share in [2**-63, 1] from ``"1%"`` or ``"0.25 %"`` (a smaller share is less than one
    snapshot in as many as an entity can hold).

    Raises:
        PolicyError: naming ``what``, for anything else.
    """
    if not isinstance(value, str):
        raise PolicyError(f"{what}: must be a percentage such as \"1%\", got {shown(value)}")
    text = value.strip()
    number, unit = _quantity(text[:-1] if text.endswith("%") else text, what,
                             "a percentage such as 1%")
    if unit or not text.endswith("%") or not 0 < number <= 100:
        raise PolicyError(f"{what}: must be a percentage in (0, 100], got {shown(value)}")
    if number / 100.0 < MIN_SHARE:
        raise PolicyError(f"{what}: must be at least {MIN_SHARE * 100:.3g} % (2**-63), "
                          f"got {shown(value)}")
    return number / 100.0


def shown(value: object) -> str:
    """``repr(value)`` for a message: short, one line (a huge integer by its digit count, a
    long or nested value cut after 60 characters)."""
    if isinstance(value, int) and value.bit_length() > 196:  # over 60 digits
        return f"an integer of about {int(value.bit_length() * 0.30103) + 1} digits"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _quantity(value: Any, what: str, example: str) -> tuple[float, str]:
    """A number and its unit (``""`` if none) from a number or a text; an integer too large
    for a float counts as infinite (refused)."""
    if isinstance(value, bool):
        raise PolicyError(f"{what}: must be {example}, got {value!r}")
    if isinstance(value, (int, float)):
        number, unit = _as_float(value), ""
    elif isinstance(value, str):
        m = _QUANTITY.match(value)
        if m is None:
            raise PolicyError(f"{what}: must be {example}, got {shown(value)}")
        number, unit = float(m.group(1)), m.group(2)
    else:
        raise PolicyError(f"{what}: must be {example}, got {shown(value)}")
    if not math.isfinite(number) or number < 0:
        raise PolicyError(f"{what}: must be finite and not negative ({example}), "
                          f"got {shown(value)}")
    return number, unit


def _as_float(value: int | float) -> float:
    """``float(value)``, or infinity for an integer beyond the floats."""
    try:
        return float(value)
    except OverflowError:
        return math.inf


def _number(value: Any, what: str, expected: str) -> float:
    """A TOML number (not a boolean) as a float; one too large for a float is infinite."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PolicyError(f"{what} must be {expected}, got {shown(value)}")
    return _as_float(value)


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
        age_decay: d of the eviction value's age weight
            (:func:`robolethe.offline.value.age_weights`; ``None``: its default 0.5).
        coverage: the coverage trace's ratio ``r`` (``None``: off): sleep never evicts the
            last snapshot of a span of an entity's past, spans taken from the entity's
            newest snapshot back, each of length ``max(s0, r × age at its start)``
            (:func:`coverage_edges`), so the far past is coarser and never empty.
        last_seen_m: (``None``: off) image entities are evicted by
            :mod:`robolethe.offline.lastseen`'s loss, the answers to "where did I last see
            this?" a frame would change, with places this many metres apart.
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
    coverage: float | None = None
    age_decay: float | None = None
    last_seen_m: float | None = None

    def __post_init__(self) -> None:
        if self.bytes is not None and self.bytes < 1:
            raise ValueError(f"bytes must be at least 1 byte, got {self.bytes}")
        if self.bytes is not None and self.bytes_share is not None:
            raise ValueError("give bytes in bytes or as a share, not both")
        if self.bytes_share is not None and not MIN_SHARE <= self.bytes_share <= 1:
            raise ValueError(f"bytes as a share must be in [2**-63, 100 %], got "
                             f"{self.bytes_share:g}")
        if self.bytes_per_hour is not None and self.bytes_per_hour < 1:
            raise ValueError(f"bytes_per_hour must be at least 1 byte, got {self.bytes_per_hour}")
        for key, name in (("bytes", "bytes"), ("bytes_per_hour", "bytes_per_hour"),
                          ("floor", "floor_bytes")):
            size = getattr(self, name)
            if size is not None and size > MAX_SIZE:
                raise ValueError(f"{key} must be at most 2**63 − 1 bytes, got {shown(size)}")
        rate = self.snapshots_per_hour
        if rate is not None and not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"snapshots_per_hour must be > 0, got {rate}")
        if rate is not None and not MIN_SNAPSHOTS_PER_HOUR <= rate <= MAX_SNAPSHOTS_PER_HOUR:
            raise ValueError(f"snapshots_per_hour must be from {MIN_SNAPSHOTS_PER_HOUR:.3g} "
                             f"(one snapshot in 2**63 ns) to {MAX_SNAPSHOTS_PER_HOUR:.3g} (one "
                             f"per ns), got {rate:g}")
        if not (math.isfinite(self.protect_recent_s) and self.protect_recent_s >= 0
                and self.protect_recent_s * 1e9 < 2.0**63):
            raise ValueError(f"protect_recent must be from 0 to 9.223e+09 s (2**63 ns), got "
                             f"{self.protect_recent_s:g}")
        if self.floor_bytes is not None and self.floor_share is not None:
            raise ValueError("give floor in bytes or as a share, not both")
        if self.floor_share is not None and not 0 <= self.floor_share <= 1:
            raise ValueError(f"floor as a share must be in [0, 1], got {self.floor_share}")
        if isinstance(self.fill, bool) or not (math.isfinite(self.fill) and self.fill >= 1):
            raise ValueError(f"fill must be a number >= 1, got {self.fill!r}")
        d = self.age_decay
        if d is not None and (isinstance(d, bool) or not (math.isfinite(d) and 0 <= d <= 10)):
            raise ValueError(f"age_decay must be a number in [0, 10], got {d!r}")
        cov = self.coverage
        if cov is not None and (isinstance(cov, bool) or not (math.isfinite(cov)
                                                               and 0 < cov <= MAX_COVERAGE)):
            raise ValueError(f"coverage must be a number in (0, {MAX_COVERAGE:g}] or false, "
                             f"got {cov!r}")
        ls = self.last_seen_m
        if ls is not None and (isinstance(ls, bool) or not (math.isfinite(ls)
                                                             and 0 < ls <= MAX_LAST_SEEN_M)):
            raise ValueError(f"last_seen must be a distance in (0, {MAX_LAST_SEEN_M:g}] m or "
                             f"false, got {ls!r}")
        if self.fill != 1 and self.bytes_share is None:
            raise ValueError("fill needs a byte budget given as a share (bytes = \"1%\"): it "
                             "multiplies that share for the online stage")
        if (self.floor_bytes is not None and self.bytes is not None
                and self.floor_bytes > self.bytes):
            raise ValueError(f"the floor ({self.floor_bytes} bytes) is above the budget "
                             f"({self.bytes} bytes): floor must be at most bytes")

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
            kw["snapshots_per_hour"] = _number(doc["snapshots_per_hour"],
                                               f"{where}: `snapshots_per_hour`", "a number")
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
            kw["fill"] = _number(doc["fill"], f"{where}: `fill`", "a number >= 1")
        if "age_decay" in doc:
            kw["age_decay"] = _number(doc["age_decay"], f"{where}: `age_decay`",
                                      "a number in [0, 10]")
        if "coverage" in doc and doc["coverage"] is not False:
            kw["coverage"] = _number(doc["coverage"], f"{where}: `coverage`",
                                     f"a number in (0, {MAX_COVERAGE:g}] or false")
        if "last_seen" in doc and doc["last_seen"] is not False:
            kw["last_seen_m"] = _number(doc["last_seen"], f"{where}: `last_seen`",
                                        f"metres in (0, {MAX_LAST_SEEN_M:g}] or false")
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
        if self.age_decay is not None:
            parts.append("eviction weighs every age alike (age_decay = 0)"
                         if self.age_decay == 0 else
                         f"eviction weighs age by ((T + Δ̄) / (age + Δ̄))^{self.age_decay:g}")
        if self.coverage is not None:
            parts.append(f"a trace of every stretch of the past kept (one snapshot per span "
                         f"of {self.coverage:g} × its age, at least s0)")
        if self.last_seen_m is not None:
            parts.append("camera frames evicted by what they last show (where did I last see "
                         f"it?, places within {self.last_seen_m:g} m as one)")
        return "; ".join(parts) if parts else "no budget"


def coverage_edges(max_age_ns: int, ratio: float, cap: int) -> list[int] | None:
    """The coverage spans of an entity's past, as ages (ns) of their edges.

    Spans run back from age 0: ``e_0 = 0``, ``e_{k+1} = e_k + max(s0, ratio · e_k)``, until
    they cover ``max_age_ns``; ``s0`` (the shortest span) is the least, to 1 ns, for which
    there are at most ``cap`` spans. So the recent past has spans of ``s0`` for the first
    ``s0 / ratio``, and older spans grow geometrically: about ``1/ratio + ln(ratio · A /
    s0) / ln(1 + ratio)`` spans over an age ``A``.

    Returns:
        The edges ``[e_0, …, e_n]`` (``e_n > max_age_ns``), or ``None`` when ``cap < 2`` or
        the past is a single instant (nothing to cover beyond the newest snapshot).
    """
    if cap < 2 or max_age_ns <= 0:
        return None

    def spans(s0: float) -> int:
        e, n = 0.0, 0
        while e <= max_age_ns:
            e += max(s0, ratio * e)
            n += 1
            if n > cap:
                break
        return n

    lo, hi = 1.0, float(max_age_ns) + 1.0  # spans(hi) == 1
    if spans(lo) <= cap:
        hi = lo
    for _ in range(64):
        if hi - lo <= max(1.0, lo * 1e-6):
            break
        mid = math.sqrt(lo * hi)
        if spans(mid) <= cap:
            hi = mid
        else:
            lo = mid
    edges, e = [0], 0.0
    while e <= max_age_ns:
        e += max(hi, ratio * e)
        edges.append(int(math.ceil(e)))
    return edges
