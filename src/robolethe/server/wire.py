"""The wire format: protobuf messages built at import time, with bulk arrays outside protobuf.

The schema (``memory.proto`` beside this file, rendered from :data:`SCHEMA` by
:func:`render_proto`) is plain proto3, so a client in any language can talk to a memory
server with generated code. In Python we build the message classes from :data:`SCHEMA` at
import time instead of committing ``protoc`` output: generated code is tied to the protobuf
release that generated it, a runtime schema works with every supported release.

Bulk data. Every message that carries arrays has ``repeated bytes blobs = 1``; an
:class:`Array` value names its dtype, shape and the index of its blob. Protobuf would copy each
blob twice on the way out (``tobytes()``, then serialisation) and once on the way in, so this
module writes and reads the ``blobs`` entries itself: :func:`encode` joins the array memory
straight into the message (one copy, the least a Python gRPC call allows) and :func:`decode`
returns each blob as an offset into the received message, which becomes a NumPy array with
:func:`numpy.frombuffer` without a copy. Because the blobs go first, as field 1, the bytes are a
valid protobuf message either way: generated code elsewhere reads and writes them as usual.

Evolution. A field or call is added under a new number or name, never renumbered, so a peer
that predates it skips it (proto3 ignores unknown fields). Storage tiers came that way:
``Snapshot.tiers`` (field 7) beside ``reconstructed``, which still names the latent fields
for older clients (they read lossy fields as raw); ``EntityInfo``, which an older server
answers with ``UNIMPLEMENTED``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message

from robolethe.errors import SnapshotError
from robolethe.ids import MemoryID
from robolethe.snapshot import ARRAY_KINDS, FieldSpec, Snapshot
from robolethe.store.base import EntityInfo

PACKAGE = "robolethe.v1"
SERVICE = "Memory"
PROTO_FILE = "robolethe/v1/memory.proto"

#: Messages: name → fields ``(name, type, number[, oneof])``; ``type`` is a scalar type, a
#: message name, or either prefixed with ``"repeated "`` or (scalars, for explicit presence)
#: ``"optional "``. A field added later takes a new number, so older peers skip it (proto3).
SCHEMA: dict[str, list[tuple[Any, ...]]] = {
    "Empty": [],
    "Array": [("blob", "uint32", 1), ("dtype", "string", 2), ("shape", "repeated int64", 3)],
    "Value": [("int_value", "int64", 1, "kind"), ("float_value", "double", 2, "kind"),
              ("bool_value", "bool", 3, "kind"), ("str_value", "string", 4, "kind"),
              ("array", "Array", 5, "kind")],
    "Field": [("name", "string", 1), ("value", "Value", 2)],
    "FieldTier": [("field", "string", 1), ("tier", "string", 2)],
    "Snapshot": [("entity", "string", 1), ("time_ns", "int64", 2), ("has_data", "bool", 3),
                 ("fields", "repeated Field", 4), ("reconstructed", "repeated string", 5),
                 ("source", "string", 6), ("tiers", "repeated FieldTier", 7)],
    "CommitRequest": [("blobs", "repeated bytes", 1), ("entity", "string", 2),
                      ("time_ns", "int64", 3), ("fields", "repeated Field", 4)],
    "SnapshotsReply": [("blobs", "repeated bytes", 1), ("snapshots", "repeated Snapshot", 2)],
    "InfoReply": [("name", "string", 1), ("policy", "string", 2), ("ltm", "string", 3),
                  ("version", "string", 4), ("pid", "int64", 5), ("file_bytes", "int64", 6)],
    "EntitiesReply": [("entities", "repeated string", 1)],
    "FindRequest": [("entity", "string", 1), ("time_ns", "int64", 2), ("with_data", "bool", 3)],
    "RangeRequest": [("entity", "string", 1), ("start_ns", "int64", 2), ("end_ns", "int64", 3),
                     ("with_data", "bool", 4)],
    "EntityRequest": [("entity", "string", 1), ("with_data", "bool", 2)],
    "FieldSpec": [("name", "string", 1), ("kind", "string", 2), ("dtype", "string", 3),
                  ("shape", "repeated int64", 4)],
    "Count": [("name", "string", 1), ("n", "int64", 2)],
    "FieldCounts": [("field", "string", 1), ("counts", "repeated Count", 2)],
    "EntityInfoReply": [
        ("entity", "string", 1), ("fields", "repeated FieldSpec", 2), ("offered", "int64", 3),
        ("kept_online", "int64", 4), ("forgotten_offline", "int64", 5), ("stored", "int64", 6),
        ("stored_bytes", "int64", 7), ("offered_bytes", "int64", 8),
        ("first_ns", "optional int64", 9), ("last_ns", "optional int64", 10),
        ("bytes_per_tier", "repeated Count", 11), ("field_tiers", "repeated FieldCounts", 12),
        ("codecs", "repeated FieldCounts", 13), ("recorded_bytes", "int64", 14),
        ("sampled", "int64", 15), ("sampled_bytes", "int64", 16)],
}

#: The service: method → (request, reply, reply is a stream).
METHODS: dict[str, tuple[str, str, bool]] = {
    "Info": ("Empty", "InfoReply", False),
    "Commit": ("CommitRequest", "Empty", False),
    "Flush": ("Empty", "Empty", False),
    "Entities": ("Empty", "EntitiesReply", False),
    "Latest": ("FindRequest", "SnapshotsReply", False),
    "AtOrBefore": ("FindRequest", "SnapshotsReply", False),
    "AtOrAfter": ("FindRequest", "SnapshotsReply", False),
    "Nearest": ("FindRequest", "SnapshotsReply", False),
    "Range": ("RangeRequest", "SnapshotsReply", True),
    "IterBackward": ("EntityRequest", "SnapshotsReply", True),
    "Subscribe": ("EntityRequest", "SnapshotsReply", True),
    "EntityInfo": ("EntityRequest", "EntityInfoReply", False),
}

_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {"string": _F.TYPE_STRING, "bytes": _F.TYPE_BYTES, "int64": _F.TYPE_INT64,
            "uint32": _F.TYPE_UINT32, "double": _F.TYPE_DOUBLE, "bool": _F.TYPE_BOOL}
_BLOBS_FIELD = 1
_BLOB_TAG = bytes([(_BLOBS_FIELD << 3) | 2])  # field 1, wire type 2 (length-delimited)


def file_descriptor(schema: Mapping[str, Sequence[tuple[Any, ...]]] | None = None,
                    methods: Mapping[str, tuple[str, str, bool]] | None = None,
                    ) -> descriptor_pb2.FileDescriptorProto:
    """The protocol as a protobuf file descriptor (default: :data:`SCHEMA`, :data:`METHODS`).

    Another schema builds the protocol as an older (or newer) peer knows it, which is how the
    tests check what such a peer reads of our messages.
    """
    schema = SCHEMA if schema is None else schema
    methods = METHODS if methods is None else methods
    fdp = descriptor_pb2.FileDescriptorProto(name=PROTO_FILE, package=PACKAGE, syntax="proto3")
    for msg_name, fields in schema.items():
        msg = fdp.message_type.add(name=msg_name)
        oneofs: list[str] = []
        for name, kind, number, *oneof in fields:
            label, base = _label(kind)
            f = msg.field.add(name=name, number=number,
                              label=_F.LABEL_REPEATED if label == "repeated" else _F.LABEL_OPTIONAL)
            if base in _SCALARS:
                f.type = _SCALARS[base]
            else:
                f.type = _F.TYPE_MESSAGE
                f.type_name = f".{PACKAGE}.{base}"
            if label == "optional":
                # proto3 explicit presence: a synthetic one-field oneof named "_<field>".
                f.proto3_optional = True
                oneof = [f"_{name}"]
            if oneof:
                if oneof[0] not in oneofs:
                    oneofs.append(oneof[0])
                    msg.oneof_decl.add(name=oneof[0])
                f.oneof_index = oneofs.index(oneof[0])
    service = fdp.service.add(name=SERVICE)
    for method, (request, reply, stream) in methods.items():
        service.method.add(name=method, input_type=f".{PACKAGE}.{request}",
                           output_type=f".{PACKAGE}.{reply}", server_streaming=stream)
    return fdp


def _label(kind: str) -> tuple[str, str]:
    """``("repeated" | "optional" | "", base type)`` of a :data:`SCHEMA` field type."""
    for label in ("repeated", "optional"):
        if kind.startswith(label + " "):
            return label, kind.removeprefix(label + " ")
    return "", kind


def message_classes(fdp: descriptor_pb2.FileDescriptorProto) -> dict[str, type[Message]]:
    """Message classes by name for a file descriptor, in a pool of their own (so that our
    names cannot clash with another library's in the default pool, nor with another schema)."""
    pool = descriptor_pool.DescriptorPool()
    # types-protobuf leaves DescriptorPool's methods unannotated.
    pool.Add(fdp)  # type: ignore[no-untyped-call]
    return {msg.name: message_factory.GetMessageClass(
                pool.FindMessageTypeByName(f"{PACKAGE}.{msg.name}"))  # type: ignore[no-untyped-call]
            for msg in fdp.message_type}


#: Message classes by name.
MESSAGES: dict[str, type[Message]] = message_classes(file_descriptor())


def method_path(method: str) -> str:
    """The gRPC path of a method, e.g. ``/robolethe.v1.Memory/Commit``."""
    return f"/{PACKAGE}.{SERVICE}/{method}"


def render_proto() -> str:
    """The schema as a ``.proto`` file, for generating clients in other languages.

    ``python -m robolethe.server.wire`` writes it to ``memory.proto`` beside this module (a
    test checks that the file is what this renders).
    """
    lines = [
        "// robolethe memory server protocol. Rendered by robolethe.server.wire.render_proto()",
        "// (python -m robolethe.server.wire); do not edit by hand. Arrays: Array.blob indexes",
        "// the message's `blobs`, which hold the raw array bytes in C order; dtype is a NumPy",
        "// dtype string such as \"|u1\" or \"<f8\".",
        "// Fidelity: Snapshot.tiers names each field not returned as recorded, with tier",
        "// \"lossy\" (a lossy image codec's version) or \"latent\" (decoded from a latent",
        "// vector); a field not named is \"raw\". Snapshot.reconstructed names the latent ones",
        "// again (all that peers older than `tiers` read). EntityInfo: what the LTM holds of",
        "// one entity, as `robolethe info` shows it (bytes per tier; per field, snapshots per",
        "// tier and codec; first_ns and last_ns absent when it stores no snapshot;",
        "// EntityRequest.with_data is not used). InfoReply.file_bytes: the LTM file with its",
        "// write-ahead log.",
        "// Requests carry `authorization: Bearer <token>` metadata; a failed call names the",
        "// robolethe error class in the `robolethe-error` trailing metadata.",
        'syntax = "proto3";',
        "",
        f"package {PACKAGE};",
        "",
    ]
    for msg_name, fields in SCHEMA.items():
        if not fields:
            lines += [f"message {msg_name} {{}}", ""]
            continue
        lines.append(f"message {msg_name} {{")
        open_oneof = None
        for name, kind, number, *oneof in fields:
            group = oneof[0] if oneof else None
            if group != open_oneof:
                if open_oneof is not None:
                    lines.append("  }")
                if group is not None:
                    lines.append(f"  oneof {group} {{")
                open_oneof = group
            indent = "    " if group else "  "
            lines.append(f"{indent}{kind} {name} = {number};")
        if open_oneof is not None:
            lines.append("  }")
        lines += ["}", ""]
    lines.append(f"service {SERVICE} {{")
    for method, (request, reply, stream) in METHODS.items():
        lines.append(f"  rpc {method}({request}) returns ({'stream ' if stream else ''}{reply});")
    lines.append("}")
    return "\n".join(lines) + "\n"


# --- framing of the bulk blobs --------------------------------------------------------------


def _varint(n: int) -> bytes:
    out = bytearray()
    while n > 0x7F:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _read_varint(data: memoryview, pos: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        if pos >= len(data) or shift > 63:
            raise DecodeError("truncated or overlong varint")
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7


class Blob(NamedTuple):
    """Where one blob's bytes lie: ``length`` bytes from ``offset`` in ``buffer``."""

    buffer: Any
    offset: int
    length: int


def encode(message: Message, blobs: Sequence[np.ndarray] = ()) -> bytes:
    """Serialise ``message`` with ``blobs`` as its field-1 ``blobs``, copying each array once.

    Args:
        message: a message whose ``blobs`` field is empty (or absent).
        blobs: C-contiguous arrays, in the order the message's :class:`Array` values index.

    Returns:
        The message bytes.
    """
    parts: list[Any] = []
    for array in blobs:
        flat = array.reshape(-1).view(np.uint8)  # a byte view of the same memory
        parts += (_BLOB_TAG, _varint(flat.nbytes), flat)
    parts.append(message.SerializeToString())
    return b"".join(parts)


def decode(name: str, data: bytes) -> tuple[Message, list[Blob]]:
    """Parse a message, returning its blobs as places in ``data`` rather than copies.

    Args:
        name: the message type, a key of :data:`MESSAGES`.
        data: the received bytes.

    Returns:
        The message (its ``blobs`` field cleared) and its blobs in order.

    Raises:
        SnapshotError: the bytes are not a valid message of that type.
    """
    cls = MESSAGES[name]
    view = memoryview(data)
    blobs: list[Blob] = []
    pos = 0
    has_blobs = "blobs" in cls.DESCRIPTOR.fields_by_name
    try:
        # Our encoder (and any protobuf serialiser, which writes fields in number order) puts
        # the blobs first; anything after the first other field goes through protobuf.
        while has_blobs and pos < len(view) and view[pos] == _BLOB_TAG[0]:
            length, start = _read_varint(view, pos + 1)
            if start + length > len(view):
                raise DecodeError("blob runs past the end of the message")
            blobs.append(Blob(data, start, length))
            pos = start + length
        # protobuf parses any bytes-like object; types-protobuf says bytes only. The view
        # avoids copying the (possibly large) tail.
        message = cls.FromString(view[pos:])  # type: ignore[arg-type]
    except (DecodeError, IndexError, ValueError) as err:
        raise SnapshotError(f"malformed {name} message: {err}") from err
    if has_blobs and len(message.blobs):  # type: ignore[attr-defined]
        blobs.extend(Blob(b, 0, len(b)) for b in message.blobs)  # type: ignore[attr-defined]
        del message.blobs[:]  # type: ignore[attr-defined]
    return message, blobs


# --- field values -------------------------------------------------------------------------


def put_fields(target: Any, fields: Mapping[str, Any], blobs: list[np.ndarray]) -> None:
    """Add ``fields`` (already validated values) to a repeated ``Field`` message field.

    Arrays are appended to ``blobs`` (made C-contiguous, which copies only if they were not).

    Raises:
        SnapshotError: a string is not valid Unicode text (protobuf strings are UTF-8).
    """
    for name, value in fields.items():
        entry = target.add(name=name)
        v = entry.value
        if isinstance(value, np.ndarray):
            array = np.ascontiguousarray(value)
            v.array.blob = len(blobs)
            v.array.dtype = array.dtype.str
            v.array.shape.extend(array.shape)
            blobs.append(array)
        elif isinstance(value, (bool, np.bool_)):
            v.bool_value = bool(value)
        elif isinstance(value, (int, np.integer)):
            v.int_value = int(value)
        elif isinstance(value, (float, np.floating)):
            v.float_value = float(value)
        else:
            try:
                v.str_value = value
            except ValueError as err:
                raise SnapshotError(f"field {name!r}: string is not valid Unicode: {err}") from err


def get_fields(fields: Sequence[Any], blobs: Sequence[Blob], where: str) -> dict[str, Any]:
    """Values of repeated ``Field`` messages; arrays are read-only views of the message bytes.

    Args:
        fields: the ``Field`` messages.
        blobs: the message's blobs, as returned by :func:`decode`.
        where: names the snapshot in error messages.

    Returns:
        Field name → value.

    Raises:
        SnapshotError: a field has no value, a bad dtype, or a shape that does not match its
            blob (so a malformed request never reaches the memory).
    """
    out: dict[str, Any] = {}
    for entry in fields:
        v = entry.value
        kind = v.WhichOneof("kind")
        if kind is None:
            raise SnapshotError(f"{where}: field {entry.name!r} has no value")
        if kind != "array":
            out[entry.name] = getattr(v, kind)
            continue
        a = v.array
        try:
            dtype = np.dtype(a.dtype)
        except TypeError as err:
            raise SnapshotError(f"{where}: field {entry.name!r} has bad dtype {a.dtype!r}") from err
        if dtype.kind not in ARRAY_KINDS or dtype.fields is not None or dtype.subdtype:
            raise SnapshotError(f"{where}: field {entry.name!r} has unsupported dtype {dtype}")
        if a.blob >= len(blobs):
            raise SnapshotError(f"{where}: field {entry.name!r} names missing blob {a.blob}")
        shape = tuple(a.shape)
        count = int(np.prod(shape, dtype=object)) if shape else 1
        blob = blobs[a.blob]
        if any(n < 0 for n in shape) or count * dtype.itemsize != blob.length:
            raise SnapshotError(f"{where}: field {entry.name!r} shape {list(shape)} of {dtype} "
                                f"does not match its {blob.length} bytes")
        array = np.frombuffer(blob.buffer, dtype=dtype, count=count,
                              offset=blob.offset).reshape(shape)
        if not array.flags.aligned:
            # Only small arrays of wide types land unaligned; some kernels need alignment.
            array = array.copy()
            array.flags.writeable = False
        out[entry.name] = array
    if len(out) != len(fields):
        raise SnapshotError(f"{where}: a field name is given twice")
    return out


def put_snapshot(reply: Any, snap: Snapshot, blobs: list[np.ndarray]) -> None:
    """Append ``snap`` to a ``SnapshotsReply``'s snapshots (arrays to ``blobs``).

    Its fidelity goes with it: ``tiers`` field by field, and the latent fields once more in
    ``reconstructed`` (what a peer older than ``tiers`` reads).
    """
    msg = reply.snapshots.add(entity=str(snap.id), time_ns=snap.time_ns,
                              has_data=snap.fields is not None, source=snap.source)
    msg.reconstructed.extend(sorted(snap.reconstructed))
    for name, tier in snap.tiers.items():
        msg.tiers.add(field=name, tier=tier)
    if snap.fields is not None:
        put_fields(msg.fields, snap.fields, blobs)


def get_snapshots(data: bytes) -> list[Snapshot]:
    """The snapshots of an encoded ``SnapshotsReply``.

    A reply from a server older than ``tiers`` carries only ``reconstructed``: those fields
    are the ``"latent"`` ones, and every other field reads as ``"raw"`` (such a server cannot
    say which are lossy).

    Raises:
        SnapshotError: the reply is malformed.
    """
    reply, blobs = decode("SnapshotsReply", data)
    out = []
    for msg in reply.snapshots:  # type: ignore[attr-defined]
        eid = MemoryID.parse(msg.entity)
        where = f"{eid}@{msg.time_ns}"
        fields = get_fields(msg.fields, blobs, where) if msg.has_data else None
        tiers = _tiers(msg, where)
        out.append(Snapshot(eid, msg.time_ns, fields, frozenset(msg.reconstructed), msg.source,
                            tiers=tiers))
    return out


def _tiers(msg: Any, where: str) -> dict[str, str]:
    """A ``Snapshot`` message's fidelity per field (see :func:`get_snapshots`).

    A tier this release does not know is kept as sent (a newer server's finer ladder);
    ``"raw"`` sent explicitly means the same as not naming the field.

    Raises:
        SnapshotError: an empty tier, a field named twice, or a field marked reconstructed
            whose tier is not ``"latent"``.
    """
    tiers: dict[str, str] = {}
    for entry in msg.tiers:
        if not entry.tier:
            raise SnapshotError(f"{where}: field {entry.field!r} has an empty tier")
        if entry.field in tiers:
            raise SnapshotError(f"{where}: field {entry.field!r} has two tiers")
        tiers[entry.field] = entry.tier
    for name in msg.reconstructed:
        if tiers.setdefault(name, "latent") != "latent":
            raise SnapshotError(f"{where}: field {name!r} is reconstructed but its tier is "
                                f"{tiers[name]!r}")
    return {name: tier for name, tier in tiers.items() if tier != "raw"}


def snapshots_reply(snaps: Iterable[Snapshot]) -> bytes:
    """Encode snapshots as one ``SnapshotsReply``."""
    reply = MESSAGES["SnapshotsReply"]()
    blobs: list[np.ndarray] = []
    for snap in snaps:
        put_snapshot(reply, snap, blobs)
    return encode(reply, blobs)


# --- what the LTM holds of an entity ----------------------------------------------------------


def entity_info_reply(info: EntityInfo) -> bytes:
    """Encode an :class:`~robolethe.store.base.EntityInfo` as an ``EntityInfoReply``."""
    msg: Any = MESSAGES["EntityInfoReply"](
        entity=str(info.id), offered=info.offered, kept_online=info.kept_online,
        forgotten_offline=info.forgotten_offline, stored=info.stored,
        stored_bytes=info.stored_nbytes, offered_bytes=info.offered_nbytes,
        recorded_bytes=info.recorded_nbytes, sampled=info.sampled,
        sampled_bytes=info.sampled_nbytes)
    if info.first_ns is not None:
        msg.first_ns = info.first_ns
    if info.last_ns is not None:
        msg.last_ns = info.last_ns
    for name, spec in info.schema.items():
        msg.fields.add(name=name, kind=spec.kind, dtype=spec.dtype, shape=list(spec.shape))
    _put_counts(msg.bytes_per_tier, info.bytes_per_tier)
    for target, per_field in ((msg.field_tiers, info.field_tiers), (msg.codecs, info.codecs)):
        for name, counts in per_field.items():
            _put_counts(target.add(field=name).counts, counts)
    return bytes(msg.SerializeToString())


def get_entity_info(data: bytes) -> EntityInfo:
    """The :class:`~robolethe.store.base.EntityInfo` of an encoded ``EntityInfoReply``.

    Raises:
        SnapshotError: the reply is malformed.
    """
    msg: Any = decode("EntityInfoReply", data)[0]
    eid = MemoryID.parse(msg.entity)
    schema: dict[str, FieldSpec] = {}
    for f in msg.fields:
        if f.name in schema:
            raise SnapshotError(f"info of {eid}: field {f.name!r} is described twice")
        schema[f.name] = FieldSpec(f.kind, f.dtype, tuple(f.shape))
    return EntityInfo(
        eid, schema, msg.offered, msg.kept_online, msg.forgotten_offline, msg.stored,
        msg.stored_bytes, msg.offered_bytes,
        msg.first_ns if msg.HasField("first_ns") else None,
        msg.last_ns if msg.HasField("last_ns") else None,
        _get_counts(msg.bytes_per_tier),
        {fc.field: _get_counts(fc.counts) for fc in msg.field_tiers},
        {fc.field: _get_counts(fc.counts) for fc in msg.codecs},
        msg.recorded_bytes, msg.sampled, msg.sampled_bytes)


def _put_counts(target: Any, counts: Mapping[str, int]) -> None:
    for name, n in counts.items():
        target.add(name=name, n=int(n))


def _get_counts(entries: Iterable[Any]) -> dict[str, int]:
    return {e.name: int(e.n) for e in entries}


if __name__ == "__main__":
    from pathlib import Path

    Path(__file__).with_name("memory.proto").write_text(render_proto())
