"""Memory IDs: one name for every level of the memory hierarchy.

The hierarchy follows ArmarX "armem": memory → core segment → provider segment → entity →
entity snapshot (one timestamp). A :class:`MemoryID` names any of these levels; its text form
is stable and parses back to an equal ID::

    Vision                                    memory
    Vision/ImageRGB                           core segment
    Vision/ImageRGB/head_camera               provider segment
    Vision/ImageRGB/head_camera/rgb           entity
    Vision/ImageRGB/head_camera/rgb@1700000000000000000   snapshot (time in ns)
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from robolethe.errors import InvalidIDError

__all__ = ["IDLike", "LEVELS", "MemoryID", "entity_id"]

#: Characters allowed in one level's name. Kept narrow so that the text form needs no escaping
#: and maps one to one onto ROS-style names and file names.
NAME_PATTERN = re.compile(r"[A-Za-z0-9_.\-]+")

LEVELS = ("memory", "core_segment", "provider_segment", "entity", "snapshot")


@dataclass(frozen=True, order=True)
class MemoryID:
    """Names a memory, core segment, provider segment, entity or entity snapshot.

    Attributes:
        memory: memory name, e.g. ``Vision``.
        core_segment: core segment name, e.g. ``ImageRGB``.
        provider_segment: provider segment name, e.g. ``head_camera``.
        entity: entity name, e.g. ``rgb``.
        time_ns: snapshot time in integer nanoseconds (the time the data refers to).
    """

    memory: str
    core_segment: str | None = None
    provider_segment: str | None = None
    entity: str | None = None
    time_ns: int | None = None

    def __hash__(self) -> int:
        # Computed once: IDs key every per-entity dict on the hot paths (commit, write).
        # Not pickled (string hashes differ between processes): see __getstate__.
        h: int | None = self.__dict__.get("_hash")
        if h is None:
            h = hash((self.memory, self.core_segment, self.provider_segment, self.entity,
                      self.time_ns))
            object.__setattr__(self, "_hash", h)
        return h

    def __getstate__(self) -> dict[str, object]:
        return {k: v for k, v in self.__dict__.items() if k != "_hash"}

    def __post_init__(self) -> None:
        names = (self.memory, self.core_segment, self.provider_segment, self.entity)
        seen_missing = False
        for level, name in zip(LEVELS, names, strict=False):  # LEVELS[4] is the snapshot
            if name is None:
                if level == "memory":
                    raise InvalidIDError("a MemoryID needs at least a memory name")
                seen_missing = True
                continue
            if seen_missing:
                raise InvalidIDError(f"{level} {name!r} given without the levels above it")
            if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
                raise InvalidIDError(
                    f"invalid {level} name {name!r}: use letters, digits and _ . - only"
                )
        if self.time_ns is not None:
            if self.entity is None:
                raise InvalidIDError("a snapshot time needs a full entity ID")
            if isinstance(self.time_ns, bool) or not isinstance(self.time_ns, int):
                raise InvalidIDError(f"snapshot time must be integer ns, got {self.time_ns!r}")
            if self.time_ns < 0:
                raise InvalidIDError(f"snapshot time must be >= 0 ns, got {self.time_ns}")

    @classmethod
    def parse(cls, text: str | MemoryID) -> MemoryID:
        """Parse the text form (``Memory/Core/Provider/entity@time_ns``).

        Raises:
            InvalidIDError: if the text is not a valid ID.
        """
        if isinstance(text, MemoryID):
            return text
        if not isinstance(text, str):
            raise InvalidIDError(f"a MemoryID is text, got {type(text).__name__}: {text!r}")
        path, sep, time_text = text.partition("@")
        time_ns: int | None = None
        if sep:
            if not (time_text.isascii() and time_text.isdigit()):
                raise InvalidIDError(f"invalid snapshot time {time_text!r} in ID {text!r}")
            time_ns = int(time_text)
        parts = path.split("/")
        if len(parts) > 4 or any(p == "" for p in parts):
            raise InvalidIDError(
                f"invalid ID {text!r}: expected Memory[/Core[/Provider[/entity]]][@time_ns]"
            )
        below: list[str | None] = [*parts[1:], None, None, None]  # absent levels are None
        try:
            return cls(parts[0], below[0], below[1], below[2], time_ns=time_ns)
        except InvalidIDError as err:
            raise InvalidIDError(f"invalid ID {text!r}: {err}") from err

    @property
    def level(self) -> str:
        """The level this ID names: one of :data:`LEVELS`."""
        if self.time_ns is not None:
            return "snapshot"
        level: str  # mypy reads reversed() of a fixed-length tuple as Any
        for level, name in zip(reversed(LEVELS[:4]), reversed(self.names), strict=True):
            if name is not None:
                return level
        raise AssertionError("unreachable")

    @property
    def names(self) -> tuple[str | None, ...]:
        return (self.memory, self.core_segment, self.provider_segment, self.entity)

    @property
    def is_entity(self) -> bool:
        return self.entity is not None and self.time_ns is None

    def entity_id(self) -> MemoryID:
        """This ID without the timestamp; it must name an entity or a snapshot."""
        if self.entity is None:
            raise InvalidIDError(f"{self} does not name an entity")
        return MemoryID(self.memory, self.core_segment, self.provider_segment, self.entity)

    def with_time(self, time_ns: int) -> MemoryID:
        """The snapshot ID of this entity at ``time_ns``."""
        e = self.entity_id()
        return MemoryID(e.memory, e.core_segment, e.provider_segment, e.entity, time_ns)

    def core_segment_id(self) -> MemoryID:
        if self.core_segment is None:
            raise InvalidIDError(f"{self} does not name a core segment")
        return MemoryID(self.memory, self.core_segment)

    def contains(self, other: MemoryID) -> bool:
        """Whether ``other`` lies at or below this ID in the hierarchy."""
        for mine, theirs in zip(self.names, other.names, strict=True):
            if mine is None:
                break
            if mine != theirs:
                return False
        return self.time_ns is None or self.time_ns == other.time_ns

    def __str__(self) -> str:
        text = "/".join(n for n in self.names if n is not None)
        return text if self.time_ns is None else f"{text}@{self.time_ns}"


IDLike = MemoryID | str


def entity_id(value: IDLike) -> MemoryID:
    """Coerce ``value`` to an entity-level :class:`MemoryID`.

    Raises:
        InvalidIDError: if it is malformed or does not name an entity.
    """
    mid = MemoryID.parse(value)
    if not mid.is_entity:
        raise InvalidIDError(
            f"{mid} names a {mid.level.replace('_', ' ')}, but an entity is needed "
            "(Memory/Core/Provider/entity)"
        )
    return mid
