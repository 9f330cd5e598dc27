"""Entity snapshots: the data of one entity at one time, as named fields.

A field holds a NumPy array (any shape, numeric or bool dtype, not empty), a number
(``int``, ``float``, ``bool``) or a string. Within one entity a field keeps its kind, dtype
and shape for its whole life; :class:`FieldSpec` records that contract.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.errors import SnapshotError
from robolethe.ids import MemoryID

__all__ = ["FieldSpec", "Snapshot"]

FIELD_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

#: Array dtypes a field may have (lossless round trip through the store).
ARRAY_KINDS = frozenset("biuf")


@dataclass(frozen=True)
class FieldSpec:
    """The fixed type of one field of an entity.

    Attributes:
        kind: ``"array"``, ``"int"``, ``"float"``, ``"bool"`` or ``"str"``.
        dtype: NumPy dtype string for arrays (e.g. ``"<u1"``), else ``""``.
        shape: array shape, else ``()``.
    """

    kind: str
    dtype: str = ""
    shape: tuple[int, ...] = ()

    @property
    def is_image(self) -> bool:
        """uint8/uint16 arrays shaped HxW, HxWx1, HxWx3 or HxWx4 are stored as PNG."""
        if self.kind != "array" or self.dtype not in ("|u1", "<u2", ">u2"):
            return False
        s = self.shape
        return (len(s) == 2 and min(s) >= 8) or (
            len(s) == 3 and min(s[:2]) >= 8 and s[2] in (1, 3, 4)
        )

    @property
    def is_pixels(self) -> bool:
        """An array that can hold an image's pixels, of any size (even below PNG's 8-pixel
        sides): uint8/uint16 HxW, HxWx1, HxWx3 or HxWx4, or float32 HxW (depth in metres).
        """
        if self.kind != "array" or not self.shape or min(self.shape) < 1:
            return False
        s = self.shape
        if self.dtype in ("|u1", "<u2", ">u2"):
            return len(s) == 2 or (len(s) == 3 and s[2] in (1, 3, 4))
        return self.dtype in ("<f4", ">f4") and len(s) == 2

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> FieldSpec:
        return cls(d["kind"], d.get("dtype", ""), tuple(d.get("shape", ())))

    def describe(self) -> str:
        if self.kind == "array":
            return f"array {np.dtype(self.dtype).name}{list(self.shape)}"
        return self.kind


def spec_of(value: Any) -> FieldSpec | None:
    """The :class:`FieldSpec` of a value, or ``None`` if the type is not storable."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in ARRAY_KINDS:
            return None
        return FieldSpec("array", value.dtype.str, tuple(int(n) for n in value.shape))
    if isinstance(value, (bool, np.bool_)):
        return FieldSpec("bool")
    if isinstance(value, (int, np.integer)):
        return FieldSpec("int")
    if isinstance(value, (float, np.floating)):
        return FieldSpec("float")
    if isinstance(value, str):
        return FieldSpec("str")
    return None


#: The largest field a snapshot may hold, in bytes (array data or UTF-8 text). SQLite stores
#: at most 10^9 bytes in one value; a field this size still fits after PNG or zlib, whose
#: output can be slightly larger than incompressible input.
MAX_FIELD_BYTES = 512 * 1024 * 1024


def normalise_fields(fields: Any, where: str) -> dict[str, Any]:
    """Validate committed fields; return a dict of storable values.

    Arrays are kept as given (the caller must not mutate them afterwards), NumPy scalars
    become Python numbers. ``where`` names the snapshot in error messages.

    Raises:
        SnapshotError: naming the snapshot and the field, for any invalid input.
    """
    if not isinstance(fields, Mapping):
        raise SnapshotError(f"{where}: fields must be a mapping of name to value, "
                            f"got {type(fields).__name__}")
    if not fields:
        raise SnapshotError(f"{where}: a snapshot needs at least one field")
    out: dict[str, Any] = {}
    for name, value in fields.items():
        if not isinstance(name, str) or not FIELD_NAME.fullmatch(name):
            raise SnapshotError(f"{where}: invalid field name {name!r} "
                                "(use a Python identifier)")
        spec = spec_of(value)
        if spec is None:
            raise SnapshotError(
                f"{where}: field {name!r} has unsupported type {type(value).__name__}"
                + (f" with dtype {value.dtype}" if isinstance(value, np.ndarray) else "")
                + "; use a numeric/bool NumPy array, a number or a string"
            )
        if spec.kind == "array":
            if value.size == 0:
                raise SnapshotError(f"{where}: field {name!r} is an empty array {value.shape}")
            if value.nbytes > MAX_FIELD_BYTES:
                raise SnapshotError(f"{where}: field {name!r} holds {value.nbytes} bytes, more "
                                    f"than a snapshot field may ({MAX_FIELD_BYTES} bytes)")
        elif spec.kind == "str":
            try:
                size = len(value.encode("utf-8"))
            except UnicodeEncodeError as err:
                raise SnapshotError(f"{where}: field {name!r} is not storable text: "
                                    f"{err.reason} at position {err.start}") from None
            if size > MAX_FIELD_BYTES:
                raise SnapshotError(f"{where}: field {name!r} holds {size} bytes of text, more "
                                    f"than a snapshot field may ({MAX_FIELD_BYTES} bytes)")
            value = str(value)
        elif spec.kind == "bool":
            value = bool(value)
        elif spec.kind == "int":
            value = int(value)
            if not -(2**63) <= value < 2**63:
                raise SnapshotError(f"{where}: field {name!r} int {value} exceeds 64 bits")
        elif spec.kind == "float":
            value = float(value)
        out[name] = value
    return out


def check_time(entity: Any, time_ns: Any) -> tuple[int, str]:
    """Validate a snapshot time (integer ns in [0, 2^63)); returns it and the snapshot's name.

    Raises:
        SnapshotError: not an integer, or out of range.
    """
    if isinstance(time_ns, (bool, np.bool_)) or not isinstance(time_ns, (int, np.integer)):
        raise SnapshotError(f"{entity}@{time_ns!r}: time must be integer nanoseconds, "
                            f"got {type(time_ns).__name__}")
    time_ns = int(time_ns)
    where = f"snapshot {entity}@{time_ns}"
    if not 0 <= time_ns < 2**63:
        raise SnapshotError(f"{where}: time must be in [0, 2^63) ns")
    return time_ns, where


def check_finite(value: Any, where: str, name: str) -> None:
    """Raise :class:`SnapshotError` if a compared field holds NaN or inf."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            raise SnapshotError(f"{where}: compared field {name!r} contains NaN or inf")
    elif isinstance(value, float) and not math.isfinite(value):
        raise SnapshotError(f"{where}: compared field {name!r} is {value}")


@dataclass
class Snapshot:
    """One entity snapshot as returned by queries.

    Attributes:
        id: the entity's ID (no timestamp).
        time_ns: the time the data refers to, integer nanoseconds.
        fields: field name → value, or ``None`` when queried without data.
        reconstructed: names of fields whose data was decoded from a latent (not raw).
        source: where the snapshot was found: ``"wm"``, ``"pending"`` or ``"ltm"``.
        tiers: the fidelity of fields not returned as recorded: field → ``"lossy"`` (a
            lossy image codec's version) or ``"latent"`` (decoded from a latent, as in
            ``reconstructed``); a field not named is the recorded value (see
            :meth:`fidelity`).
    """

    id: MemoryID
    time_ns: int
    fields: dict[str, Any] | None = None
    reconstructed: frozenset[str] = field(default_factory=frozenset)
    source: str = "ltm"
    tiers: Mapping[str, str] = field(default_factory=dict)

    def fidelity(self, name: str) -> str:
        """``"raw"``, ``"lossy"`` or ``"latent"``: how close field ``name`` is to the recording."""
        if name in self.reconstructed:
            return "latent"
        return self.tiers.get(name, "raw")

    @property
    def snapshot_id(self) -> MemoryID:
        return self.id.with_time(self.time_ns)

    @property
    def is_reconstruction(self) -> bool:
        """Whether any field's data is a reconstruction rather than the recorded data."""
        return bool(self.reconstructed)

    def __getitem__(self, name: str) -> Any:
        if self.fields is None:
            raise KeyError(f"{self.snapshot_id} was queried without data")
        return self.fields[name]

    def __repr__(self) -> str:
        names = "no data" if self.fields is None else ", ".join(self.fields)
        rec = " (reconstructed)" if self.reconstructed else ""
        return f"Snapshot({self.snapshot_id}, {names}{rec}, from {self.source})"
