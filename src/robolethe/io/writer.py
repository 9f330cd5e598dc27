"""One writer for every bag format robolethe produces, all-or-nothing.

The format follows the output name:

==============  ===========================================================================
``OUT.bag``     ROS 1 bag (v2.0)
``OUT.mcap``    one ROS 2 MCAP file (what ``ros2 bag record -s mcap`` writes inside its
                folder; Foxglove and ``ros2 bag`` open the file on its own)
``OUT.db3``     one ROS 2 SQLite3 file
``OUT`` (other) a ROS 2 bag folder with ``metadata.yaml``; storage MCAP unless told otherwise
==============  ===========================================================================

Everything is written under a temporary name beside ``OUT`` (see :mod:`robolethe.io.atomic`)
and renamed when the writer closes without error. MCAP output has zstd-compressed chunks, each
message's sequence number (:meth:`BagWriter.write`'s ``sequence``; ``ros2 bag record`` writes
the publisher's) and, in the rosbag2 metadata MCAP embeds, the file's real name (``OUT.mcap``
for a single file, ``NAME/NAME.mcap`` for a bag folder).
"""

from __future__ import annotations

import os
import shutil
import struct
import tempfile
import zlib
from contextlib import AbstractContextManager
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection, ConnectionExtRosbag1, ConnectionExtRosbag2
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.storage_mcap import (
    McapWriter,
    write_record,
    write_uint16,
    write_uint32,
    write_uint64,
)

from robolethe.io import types as T
from robolethe.io.atomic import atomic_output
from robolethe.io.errors import BagError

FORMATS = ("ros1", "mcap", "db3", "ros2")
STORAGES = ("mcap", "sqlite3")


class _SequencedMcap(McapWriter):
    """rosbags' MCAP storage, writing each message's sequence number and each chunk's CRC-32
    of its uncompressed records (rosbags writes 0 for both: no sequence, no check)."""

    def close_chunk(self) -> None:
        crc = zlib.crc32(self.chunk.bio.getbuffer())
        super().close_chunk()
        # The chunk index rosbags just kept holds the chunk's offset (after its start and end
        # times); the CRC lies after the record's opcode, length, times and size.
        (start,) = struct.unpack_from("<Q", self.chunks[-1].getbuffer(), 16)
        end = self.bio.tell()
        self.bio.seek(start + 1 + 8 + 24)
        self.bio.write(struct.pack("<I", crc))
        self.bio.seek(end)

    #: The sequence number of the next message written (set by :meth:`BagWriter.write`).
    sequence = 0

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        # rosbags' McapWriter.write (0.11), with the sequence field filled in
        self.message_start_time = min(timestamp, self.message_start_time)
        self.message_end_time = max(timestamp, self.message_end_time)
        self.channel_stats[connection.id] += 1
        self.chunk.message_start_time = min(timestamp, self.chunk.message_start_time)
        self.chunk.message_end_time = max(timestamp, self.chunk.message_end_time)
        self.chunk.msgs[connection.id].append((timestamp, self.chunk.bio.tell()))
        rec = BytesIO()
        write_uint16(rec, connection.id)
        write_uint32(rec, self.sequence & 0xFFFFFFFF)
        write_uint64(rec, timestamp)
        write_uint64(rec, timestamp)
        rec.write(data)
        write_record(self.chunk.bio, 0x05, rec)
        if self.chunk.bio.tell() > 2**20:
            self.close_chunk()


class _Writer2(Writer2):
    STORAGE_PLUGINS = {**Writer2.STORAGE_PLUGINS, StoragePlugin.MCAP: _SequencedMcap}


def format_of(path: str | os.PathLike[str]) -> str:
    """The output format an output name asks for: ``ros1``, ``mcap``, ``db3`` or ``ros2``."""
    suffix = Path(path).suffix.lower()
    return {".bag": "ros1", ".mcap": "mcap", ".db3": "db3"}.get(suffix, "ros2")


class BagWriter(AbstractContextManager["BagWriter"]):
    """Writes one bag; use as a context manager.

    Args:
        path: the output (its suffix picks the format, see the module docstring).
        storage: storage of a ROS 2 bag folder: ``"mcap"`` or ``"sqlite3"``.
        overwrite: replace an existing output once the new one is complete.

    Raises:
        BagError: the output exists (without ``overwrite``) or cannot be created.
    """

    def __init__(self, path: str | os.PathLike[str], storage: str = "mcap",
                 overwrite: bool = False) -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown ROS 2 storage {storage!r} (known: {', '.join(STORAGES)})")
        self.path = Path(path)
        self.format = format_of(self.path)
        self.storage = {"mcap": "mcap", "db3": "sqlite3"}.get(self.format, storage)
        self.overwrite = overwrite
        self.ros1 = self.format == "ros1"
        self.typestore = T.ros1_typestore() if self.ros1 else T.ros2_typestore()
        self.messages = 0
        self.bytes = 0
        self._atomic: AbstractContextManager[Path] | None = None
        self._tmp: Path | None = None
        self._inner: Path | None = None
        self._scratch: Path | None = None
        self._writer: Writer1 | Writer2 | None = None
        self._by_topic: dict[tuple[str, str, str], Connection] = {}

    # --- lifecycle -----------------------------------------------------------------------

    def __enter__(self) -> BagWriter:
        self._atomic = atomic_output(self.path, overwrite=self.overwrite)
        self._tmp = self._atomic.__enter__()
        try:
            if self.ros1:
                self._writer = Writer1(self._tmp)
            else:
                plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
                # The storage file of a bag folder written in a scratch folder beside OUT,
                # named so that the metadata holds the real file name: OUT.mcap, or
                # NAME/NAME.mcap (the folder's files are moved into place at the end).
                self._scratch = Path(tempfile.mkdtemp(prefix=self._tmp.name + ".",
                                                      dir=self._tmp.parent))
                stem = self.path.stem if self.format != "ros2" else self.path.name
                self._inner = self._scratch / (stem or "bag")
                writer = _Writer2(self._inner, version=9, storage_plugin=plugin)
                if plugin == StoragePlugin.MCAP:
                    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
                self._writer = writer
            self._writer.open()
        except Exception as err:
            self._drop_scratch()
            self._atomic.__exit__(type(err), err, err.__traceback__)
            raise BagError(f"cannot create bag {self.path}: {err}") from err
        return self

    def _drop_scratch(self) -> None:
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
            self._scratch = None

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        assert self._atomic is not None and self._tmp is not None
        try:
            if exc_type is None:
                try:
                    self._open_writer().close()
                    if self._inner is not None:
                        suffix = ".mcap" if self.storage == "mcap" else ".db3"
                        if self.format == "ros2":
                            os.replace(self._inner, self._tmp)
                        else:
                            os.replace(self._inner / f"{self._inner.name}{suffix}", self._tmp)
                except Exception as err:
                    exc_type, exc, tb = type(err), err, err.__traceback__
                    raise BagError(f"cannot finish bag {self.path}: {err}") from err
            else:
                try:
                    self._open_writer().abort()
                except Exception:  # noqa: BLE001 - the first error is the one to report
                    pass
        finally:
            self._drop_scratch()
            self._atomic.__exit__(exc_type, exc, tb)

    def _open_writer(self) -> Writer1 | Writer2:
        """The rosbags writer, between :meth:`__enter__` and :meth:`__exit__`."""
        assert self._writer is not None, "BagWriter is not open"
        return self._writer

    def _ros1_writer(self) -> Writer1:
        assert isinstance(self._writer, Writer1), "BagWriter is not an open ROS 1 bag"
        return self._writer

    def _ros2_writer(self) -> Writer2:
        assert isinstance(self._writer, Writer2), "BagWriter is not an open ROS 2 bag"
        return self._writer

    # --- connections ---------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, latching: bool = False) -> Connection:
        """A connection for a standard message type (defined by this format's typestore).

        Args:
            topic: topic name.
            msgtype: ``pkg/msg/Type``.
            latching: mark the topic as latched (ROS 1) / transient-local (ROS 2), for
                once-only messages such as the embedded map.
        """
        if self.ros1:
            return self._ros1_writer().add_connection(topic, msgtype, typestore=self.typestore,
                                                      latching=1 if latching else None)
        qos = [_latched_qos()] if latching else []
        return self._ros2_writer().add_connection(topic, msgtype, typestore=self.typestore,
                                                  offered_qos_profiles=qos)

    def add_defined(self, topic: str, msgtype: str, msgdef: str, rihs01: str) -> Connection:
        """A ROS 2 connection for a type given by its ``ros2msg`` text and RIHS01 hash.

        Raises:
            BagError: the output is a ROS 1 bag (the bytes are CDR).
        """
        if self.ros1:
            raise BagError(f"{topic}: {msgtype} messages are stored as CDR; write them to a "
                           "ROS 2 bag (.mcap, .db3 or a folder), not .bag")
        return self._ros2_writer().add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01)

    def add_like(self, conn: Connection, typestore: Any) -> Connection:
        """A connection copying an input connection (definition, hash, QoS, caller id).

        Args:
            conn: the input bag's connection.
            typestore: the input reader's typestore, to define types the bag left undefined.

        Raises:
            BagError: the input is ROS 1 and the output ROS 2 (or back; the bytes would
                change), or a type has no definition anywhere.
        """
        is_ros1 = isinstance(conn.ext, ConnectionExtRosbag1)
        if is_ros1 != self.ros1:
            raise BagError(f"{self.path}: cannot pass {'ROS 1' if is_ros1 else 'ROS 2'} messages "
                           f"through unchanged into a {'ROS 1' if self.ros1 else 'ROS 2'} bag; "
                           "give the output the input's kind (.bag for ROS 1)")
        key = (conn.topic, conn.msgtype, repr(conn.ext))
        known = self._by_topic.get(key)
        if known is not None:
            return known
        msgdef, digest = conn.msgdef.data, conn.digest
        if self.ros1:
            assert isinstance(conn.ext, ConnectionExtRosbag1)
            out = self._ros1_writer().add_connection(conn.topic, conn.msgtype, msgdef=msgdef,
                                                     md5sum=digest, callerid=conn.ext.callerid,
                                                     latching=conn.ext.latching)
        else:
            assert isinstance(conn.ext, ConnectionExtRosbag2)
            if not msgdef or not digest:
                try:
                    gen, _ = typestore.generate_msgdef(conn.msgtype, ros_version=2)
                    msgdef = msgdef or gen
                    digest = digest or typestore.hash_rihs01(conn.msgtype)
                except Exception as err:
                    raise BagError(f"topic {conn.topic}: the bag has no definition of "
                                   f"{conn.msgtype}, and robolethe knows none") from err
            out = self._ros2_writer().add_connection(
                conn.topic, conn.msgtype, msgdef=msgdef, rihs01=digest,
                serialization_format=conn.ext.serialization_format,
                offered_qos_profiles=conn.ext.offered_qos_profiles)
        self._by_topic[key] = out
        return out

    # --- writing -------------------------------------------------------------------------

    def write(self, conn: Connection, time_ns: int, data: bytes | memoryview,
              sequence: int | None = None) -> None:
        """Write serialized bytes as they are (log time ``time_ns``, ns).

        Args:
            sequence: the MCAP message's sequence number (``None``: 0, as rosbags writes;
                export numbers each topic's messages as recorded or 1, 2, …). ROS 1 bags
                and SQLite3 storage have no such field.
        """
        writer = self._open_writer()
        storage = getattr(writer, "storage", None)
        if isinstance(storage, _SequencedMcap):
            storage.sequence = 0 if sequence is None else int(sequence)
        writer.write(conn, int(time_ns), data)
        self.messages += 1
        self.bytes += len(data)

    def write_msg(self, conn: Connection, time_ns: int, msg: Any,
                  sequence: int | None = None) -> None:
        """Serialize a message object for this format and write it."""
        if self.ros1:
            data = self.typestore.serialize_ros1(msg, conn.msgtype)
        else:
            data = self.typestore.serialize_cdr(msg, conn.msgtype)
        self.write(conn, time_ns, data, sequence)


def _latched_qos() -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)
