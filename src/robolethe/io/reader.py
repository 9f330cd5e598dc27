"""One reader for ROS 1 bags, ROS 2 bag folders (SQLite3 or MCAP) and bare MCAP/DB3 files.

A thin layer over rosbags' ``AnyReader`` that turns every failure of the layer below (a
missing file, a truncated chunk, a bad CRC, a zstd error) into one :class:`BagError` naming
the bag, with the cause kept. Messages stream in time order as
``(connection, receive time ns, raw bytes)``; nothing is held beyond the chunk being read.

rosbags reads an MCAP message's log time and data but drops its sequence number; the chunk
reader below is rosbags' own (0.11) keeping it, so the bytes of a message of an indexed MCAP
come as :class:`Sequenced` (``bytes`` with ``.sequence``) and ingest records the number as it
was (the ``ros`` field, docs/guide/streams.md). Other bags' bytes are plain ``bytes``
(:func:`sequence_of` gives 0).
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Generator, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, ConnectionExtRosbag1
from rosbags.rosbag2 import storage_mcap as _mcap
from rosbags.typesys import Stores, get_typestore

from robolethe.io import types as T
from robolethe.io.errors import BagError
from robolethe.io.topicmap import EMBEDDED_MAP_TOPIC


class Sequenced(bytes):
    """A message's bytes carrying the MCAP sequence number it was recorded with."""

    sequence: int = 0


def sequence_of(data: bytes | memoryview) -> int:
    """The recorded MCAP sequence number of a message's bytes (0: none)."""
    return int(getattr(data, "sequence", 0))


def _msgsrc(chunk: Any, channel_map: dict[int, Connection], start: int, stop: int,
            bio: Any) -> Generator[Any, None, None]:
    """rosbags' ``storage_mcap.msgsrc`` (0.11), its messages' bytes :class:`Sequenced`."""
    yield _mcap.Msg(chunk.message_start_time, 0, None, None)
    bio.seek(chunk.chunk_start_offset + 9 + 24)
    crc = _mcap.deserialize_uint32(_mcap.read_exact(bio, 4))[0]
    bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    compressed = _mcap.read_exact(bio, chunk.compressed_size)
    sub = BytesIO(_mcap.decompress(compressed, chunk.compression, chunk.uncompressed_size, crc))
    messages = []
    while sub.tell() < chunk.uncompressed_size:
        op = ord(sub.read(1))
        if op == 0x05:
            rec = BytesIO(_mcap.read_sized(sub))
            channel_id, sequence, log_time, _ = struct.unpack("<HIqq", rec.read(22))
            if start <= log_time < stop and channel_id in channel_map:
                data = Sequenced(rec.read())
                data.sequence = sequence
                messages.append(_mcap.Msg(log_time, chunk.chunk_start_offset,
                                          channel_map[channel_id], data))
        else:
            _mcap.skip_sized(sub)
    yield from sorted(messages, key=lambda x: x.timestamp)


def _keep_sequences() -> None:
    """Read MCAP chunks with :func:`_msgsrc` (where rosbags' reader is the one it copies)."""
    if getattr(_mcap, "msgsrc", None) is not _msgsrc and all(
            hasattr(_mcap, n) for n in ("Msg", "deserialize_uint32", "read_exact", "decompress",
                                        "read_sized", "skip_sized")):
        _mcap.msgsrc = _msgsrc


def describe_kind(path: Path) -> str:
    """What a bag path is: ``ros1``, ``ros2`` (folder), ``mcap`` or ``db3``.

    Raises:
        BagError: nothing is there, or it is not a bag robolethe can read.
    """
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise BagError(f"{path}: a folder, but not a ROS 2 bag (it has no metadata.yaml)")
        return "ros2"
    suffix = path.suffix.lower()
    if suffix == ".bag":
        return "ros1"
    if suffix in (".mcap", ".db3"):
        return suffix[1:]
    raise BagError(f"{path}: not a bag (expected a ROS 1 .bag file, a ROS 2 bag folder, or an "
                   ".mcap or .db3 file)")


def bag_size(path: Path) -> int:
    """Bytes a bag takes on disk (a folder: all its files)."""
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


class BagReader(AbstractContextManager["BagReader"]):
    """Reads one or more bags of one kind; use as a context manager.

    Args:
        paths: one ROS 2 bag (folder, .mcap or .db3), or one or more ROS 1 bags (read as
            one recording, merged in time).

    Raises:
        BagError: a path is missing, of mixed kinds, or the bag cannot be opened.
    """

    def __init__(self, paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> None:
        if isinstance(paths, (str, os.PathLike)):
            paths = [paths]
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise BagError("no bag given")
        kinds = {describe_kind(p) for p in self.paths}
        if len(kinds) > 1 or (len(self.paths) > 1 and kinds != {"ros1"}):
            raise BagError("read several bags together only if all are ROS 1 .bag files; "
                           f"got {', '.join(str(p) for p in self.paths)}")
        self.kind = kinds.pop()
        self.name = ", ".join(str(p) for p in self.paths)
        self.size_bytes = sum(bag_size(p) for p in self.paths)
        self._reader: AnyReader | None = None
        self._ros2_types: Any = None

    def __enter__(self) -> BagReader:
        _keep_sequences()
        reader = AnyReader(self.paths, default_typestore=T.ros2_typestore())
        try:
            reader.open()
        except Exception as err:  # rosbags raises many kinds on a damaged file
            raise BagError(f"cannot open bag {self.name}: it is truncated, corrupt or not a bag "
                           f"({_why(err)})") from err
        self._reader = reader
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    @property
    def reader(self) -> AnyReader:
        if self._reader is None:
            raise BagError(f"bag {self.name} is not open")
        return self._reader

    @property
    def is_ros1(self) -> bool:
        return self.kind == "ros1"

    @property
    def storage(self) -> str:
        """``ros1``, ``mcap`` or ``sqlite3``."""
        if self.kind == "ros2":
            meta = (self.paths[0] / "metadata.yaml").read_text(encoding="utf-8", errors="replace")
            found = re.search(r"storage_identifier:\s*['\"]?(\w+)", meta)
            return "sqlite3" if found and found.group(1) == "sqlite3" else "mcap"
        return {"ros1": "ros1", "mcap": "mcap", "db3": "sqlite3"}[self.kind]

    @property
    def connections(self) -> list[Connection]:
        return list(self.reader.connections)

    @property
    def typestore(self) -> Any:
        return self.reader.typestore

    @property
    def message_count(self) -> int:
        return sum(max(0, c.msgcount) for c in self.reader.connections)

    def messages(self, connections: Iterable[Connection] | None = None
                 ) -> Iterator[tuple[Connection, int, bytes]]:
        """Stream ``(connection, receive time ns, raw bytes)`` in time order.

        Raises:
            BagError: the bag turns out truncated or corrupt while reading.
        """
        conns = list(connections) if connections is not None else self.connections
        if not conns:
            return
        expected = sum(c.msgcount for c in conns) if all(c.msgcount > 0 for c in conns) else None
        seen = 0
        try:
            for item in self.reader.messages(connections=conns):
                seen += 1
                yield item
        except GeneratorExit:
            raise
        except Exception as err:
            raise BagError(f"bag {self.name} is truncated or corrupt: {_why(err)}") from err
        if expected is not None and seen != expected:
            # rosbags reads what the index points at; a damaged chunk can silently lose
            # messages, and only the count the bag promised gives that away.
            raise BagError(f"bag {self.name} is corrupt: its index promises {expected} messages "
                           f"on the topics read, but {seen} could be read")

    def deserialize(self, data: bytes, conn: Connection) -> Any:
        """The message object of one message's bytes.

        Raises:
            BagError: the bytes do not decode as the connection's type.
        """
        try:
            return self.reader.deserialize(data, conn.msgtype)
        except Exception as err:
            raise BagError(f"bag {self.name}, topic {conn.topic}: a {conn.msgtype} message does "
                           f"not decode: {_why(err)}") from err

    def to_cdr(self, data: bytes, conn: Connection) -> bytes:
        """A message's bytes in ROS 2 CDR (ROS 1 bytes are converted).

        Raises:
            BagError: the ROS 1 bytes do not convert (they do not fit the bag's definition).
        """
        if isinstance(conn.ext, ConnectionExtRosbag1):
            try:
                return bytes(self.ros2_typestore.ros1_to_cdr(data, conn.msgtype))
            except Exception as err:
                raise BagError(f"bag {self.name}, topic {conn.topic}: a {conn.msgtype} message "
                               f"does not convert to CDR: {_why(err)}") from err
        return bytes(data)

    @property
    def ros2_typestore(self) -> Any:
        """The types of this bag as ROS 2 defines them (for ROS 1 → CDR and ROS 2 schemas).

        A ROS 1 bag's own typestore has ROS 1 definitions (``std_msgs/Header`` with ``seq``);
        rosbags' ROS 1 → CDR conversion expects the ROS 2 ones, which it maps onto the ROS 1
        bytes (it skips ``seq`` itself). So standard types come from ROS 2 Jazzy and only
        types Jazzy lacks (custom messages) from the bag.
        """
        if not self.is_ros1:
            return self.typestore
        if self._ros2_types is None:
            store = get_typestore(Stores.ROS2_JAZZY)  # a new one: registering changes it
            own = self.typestore.fielddefs
            store.register({name: own[name] for name in own if name not in store.fielddefs})
            self._ros2_types = store
        return self._ros2_types

    def ros2_definition(self, msgtype: str) -> tuple[str, str]:
        """The ROS 2 ``ros2msg`` text and RIHS01 hash of a type this bag defines."""
        store = self.ros2_typestore
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        return msgdef, store.hash_rihs01(msgtype)

    def embedded_map(self) -> str | None:
        """The topic map robolethe embedded when it wrote this bag, if any."""
        conns = [c for c in self.reader.connections
                 if c.topic == EMBEDDED_MAP_TOPIC and T.normalize_type(c.msgtype) == T.STRING]
        if not conns:
            return None
        for conn, _, data in self.messages(conns):
            return str(self.deserialize(data, conn).data)
        return None


def _why(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return f"{text} ({type(err).__name__})" if type(err).__name__ not in text else text
