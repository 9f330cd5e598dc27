"""Record from a running ROS 2 graph into a memory: the live path of the paper's model.

Messages arrive over DDS (:mod:`.dds`: ROS 2's names, types and QoS on the wire, no ROS
install), are turned into snapshots by the same converters as ``ingest`` (a
:class:`LiveGraph` stands where a bag's reader stands, so
:class:`~robolethe.io.stream.SnapshotStream` reads live CDR bytes exactly as it reads a
bag's), and go through the policy's online filters into a :class:`~robolethe.Memory`. The
offline pass runs on a schedule (``sleep_every_s``) or when the robot is idle
(``idle_after_s``: every robot-state entity unchanged for that long, see
:class:`IdleDetector`).

::

    with Recorder("robot.ltm", policy="budget-1pct", sleep_every_s=600) as rec:
        rec.run(stop)            # until stop.is_set(); Ctrl-C in the CLI sets it

One writer: the recorder owns the LTM's writer lock while it runs; queries go through
``serve`` (the recorder can serve its own memory, :attr:`Recorder.memory`) or read-only
opens.
"""

from __future__ import annotations

import ctypes
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)

from robolethe.errors import RoboletheError
from robolethe.io import types as T
from robolethe.io.convert import FrameTracker, Skip
from robolethe.io.errors import BagError, MapError
from robolethe.io.stream import SnapshotStream, TopicStats
from robolethe.io.topicmap import TopicMap
from robolethe.memory import Memory
from robolethe.policy import Policy
from robolethe.ros import dds
from robolethe.units import format_size

__all__ = ["IdleDetector", "LiveGraph", "RecordError", "RecordReport", "RecordWarning",
           "Recorder", "release_free_memory"]

#: How often the graph is searched again for topics that appeared after the start (s).
REDISCOVER_S = 2.0
#: Topics whose publishers keep their last messages for late subscribers (transient local).
LATCHED_TOPICS = frozenset({"/tf_static"})
#: A robot-state value moves when any element changes by more than this (its units).
STILL_TOLERANCE = 1e-4
#: The longest the recording loop blocks waiting for a sample (s): how soon it notices a stop,
#: a due sleep, a status line or a rediscovery when no message arrives.
WAIT_S = 0.05
#: How often the recording loop hands the C allocator's free memory back to the system (s;
#: :func:`release_free_memory`).
RELEASE_EVERY_S = 10.0


_TRIM: Any = None


def release_free_memory() -> bool:
    """Give the pages the C allocator holds free back to the system (glibc's
    ``malloc_trim(0)``); ``False`` where there is no such call (musl, macOS, Windows).

    A recording frees megabytes of frames every second, in bursts when it falls behind (a
    reader's history and the frames taken from it are alive at once). glibc keeps what a
    burst freed for later use instead of returning it: a frame freed once raises its
    threshold for mapping large blocks on their own (up to 32 MB), so the next frames come
    from the heaps, where freed space is given back only from a heap's top. RSS then
    climbs to the largest burst so far and stays there, and fragmentation adds to it
    (docs/decisions/021). The call releases every free page of every arena.
    """
    global _TRIM
    if _TRIM is None:
        try:
            fn = ctypes.CDLL(None).malloc_trim
            fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
            _TRIM = fn
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM is False:
        return False
    _TRIM(0)  # ctypes releases the GIL for the call
    return True


class RecordError(RoboletheError):
    """The recorder cannot start or go on (a bad setting)."""


class RecordWarning(UserWarning):
    """Something of the graph is not recorded: a topic whose type differs from the map's."""


class LiveGraph:
    """The topics being recorded, seen as a bag's reader is by
    :class:`~robolethe.io.stream.SnapshotStream`: connections, and a message's CDR bytes
    decoded by the ROS 2 typestore (the recorder's bytes are already CDR).

    Args:
        topics: ``(ROS topic, ROS message type)`` pairs.
        typestore: the definitions of the types (default: ROS 2 Jazzy's, as ingest uses).
        first_id: the first connection id (connections of later discoveries continue the
            numbering).
    """

    name = "live graph"

    def __init__(self, topics: Iterable[tuple[str, str]], typestore: Any = None,
                 first_id: int = 1) -> None:
        self.typestore = typestore if typestore is not None else T.ros2_typestore()
        self.ros2_typestore = self.typestore
        self.connections: list[Connection] = []
        for n, (topic, msgtype) in enumerate(topics):
            msgdef = MessageDefinition(MessageDefinitionFormat.NONE, "")
            self.connections.append(Connection(
                first_id + n, topic, T.normalize_type(msgtype), msgdef, "", 0,
                ConnectionExtRosbag2("cdr", []), None))

    def deserialize(self, data: bytes, conn: Connection) -> Any:
        """The message object of one message's CDR bytes.

        Raises:
            BagError: the bytes do not decode as the topic's type.
        """
        try:
            # A memoryview: rosbags slices the 4-byte header off the payload, which copies a
            # bytes object (2.7 MB for a 720p frame, 0.15 ms) but not a view. Its arrays
            # (an image's pixels) are then views of the bytes DDS gave, with no copy at all.
            return self.typestore.deserialize_cdr(memoryview(data), conn.msgtype)
        except Exception as err:  # noqa: BLE001 - any decoding failure is the message's
            raise BagError(f"topic {conn.topic}: a {conn.msgtype} message does not decode: "
                           f"{err}") from err

    def to_cdr(self, data: bytes, conn: Connection) -> bytes:
        return bytes(data)

    def ros2_definition(self, msgtype: str) -> tuple[str, str]:
        """The ROS 2 ``ros2msg`` text and RIHS01 hash of a type (what export embeds)."""
        msgdef, _ = self.typestore.generate_msgdef(msgtype, ros_version=2)
        return msgdef, self.typestore.hash_rihs01(msgtype)


class IdleDetector:
    """When the robot is idle, from its own data: every robot-state entity (IDs under
    ``RobotState``: odometry, poses, joint states) has kept its values, within
    :data:`STILL_TOLERANCE`, for ``after_s`` seconds of message time, and at least one
    such entity was seen. Idle is reported once per still period: moving again re-arms it.
    """

    def __init__(self, after_s: float) -> None:
        if not after_s > 0:
            raise RecordError(f"the idle time must be positive, got {after_s!r} s")
        self.after_ns = int(after_s * 1e9)
        self._last: dict[str, np.ndarray] = {}
        self._moved_ns: int | None = None
        self._newest_ns = 0
        self._fired = False

    def update(self, entity: str, time_ns: int, fields: dict[str, Any]) -> None:
        """Take one robot-state snapshot into account (others are ignored)."""
        if not entity.startswith("RobotState"):
            return
        values = [np.asarray(v, dtype=np.float64).ravel() for v in fields.values()
                  if isinstance(v, np.ndarray) and v.dtype.kind in "fiu"]
        now = np.concatenate(values) if values else np.zeros(0)
        before = self._last.get(entity)
        self._last[entity] = now
        self._newest_ns = max(self._newest_ns, time_ns)
        moved = before is None or before.shape != now.shape or (
            now.size and float(np.max(np.abs(now - before))) > STILL_TOLERANCE)
        if moved:
            self._moved_ns = time_ns
            self._fired = False

    def idle(self) -> bool:
        """Whether the robot has just become idle (true once per still period)."""
        if self._fired or self._moved_ns is None:
            return False
        if self._newest_ns - self._moved_ns >= self.after_ns:
            self._fired = True
            return True
        return False


@dataclass
class RecordReport:
    """What a recording did.

    Attributes:
        topics: per topic, what its messages became (as ``ingest`` reports them).
        received: messages taken from DDS per topic.
        lost: messages DDS reports lost per topic (best-effort samples that did not arrive).
        overflows: takes that found a reader's history full: messages may have been
            overwritten in it before they were taken (the recorder fell behind), which DDS
            does not count as lost. What a reliable writer's own keep-last history overwrote
            before it was delivered is not seen by the reader at all (docs/decisions/018).
        sleeps: offline passes run, with why (``"schedule"``, ``"idle"``, ``"end"``).
        seconds: wall seconds recorded.
    """

    ltm: Path
    policy: str
    topics: dict[str, TopicStats] = field(default_factory=dict)
    received: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    overflows: dict[str, int] = field(default_factory=dict)
    sleeps: list[str] = field(default_factory=list)
    seconds: float = 0.0
    kept: int = 0
    offered: int = 0
    stored_bytes: int = 0

    def summary(self) -> str:
        lines = [f"recorded {sum(self.received.values())} messages into {self.ltm} "
                 f"in {self.seconds:.1f} s (policy {self.policy}): kept {self.kept} of "
                 f"{self.offered} snapshots, {format_size(self.stored_bytes)} on disk, "
                 f"{len(self.sleeps)} sleeps"]
        for topic in sorted(set(self.topics) | set(self.received)):
            st = self.topics.get(topic)
            got = self.received.get(topic, 0)
            lost = self.lost.get(topic, 0)
            what = (f"→ {st.entity}: {st.snapshots} snapshots" if st is not None and st.entity
                    else f"not recorded: {st.note}" if st is not None and st.note
                    else "not recorded")
            losses = (f", {lost} lost (DDS)" if lost else "") + (
                f", history full {self.overflows[topic]}× (messages may be lost)"
                if self.overflows.get(topic) else "")
            lines.append(f"  {topic}: {got} messages{losses} {what}")
        return "\n".join(lines)


class Recorder:
    """Records the topics of a live ROS 2 graph into an LTM through a policy.

    Args:
        ltm: the LTM to record into (created if missing; appended to if it exists).
        policy: preset name, TOML path or :class:`~robolethe.Policy`.
        topic_map: which topics become which entities (the TOML ``ingest`` reads; default:
            the default map).
        topics: record only these ROS topics (default: every topic the map routes).
        domain: the DDS domain (default: ``ROS_DOMAIN_ID``, else 0).
        sleep_every_s: run the policy's offline pass every this many seconds of wall time.
        idle_after_s: run it when the robot has been still this long (:class:`IdleDetector`).
        reliable: subscribe reliably (matches only reliable writers); default best effort,
            which matches every writer.
        discover_s: how long to wait at the start for the graph's writers to be seen.
        depth: the readers' history depth (samples DDS keeps while a sleep runs).
        capacity: working-memory capacity per entity (snapshots held before consolidation).
        release_every_s: hand the allocator's free memory back to the system this often
            (:func:`release_free_memory`; ``None``: never, RSS then keeps the largest burst).

    Raises:
        RecordError: a bad setting.
        robolethe.extras.MissingExtraError: the ``ros`` extra (cyclonedds) is missing.
    """

    def __init__(self, ltm: str | Path, policy: str | Path | Policy = "none", *,
                 topic_map: TopicMap | str | Path | None = None,
                 topics: Sequence[str] | None = None, domain: int | None = None,
                 sleep_every_s: float | None = None, idle_after_s: float | None = None,
                 reliable: bool = False, discover_s: float = 2.0, depth: int = 1000,
                 capacity: int = 100, release_every_s: float | None = RELEASE_EVERY_S) -> None:
        from robolethe.extras import require

        require("ros", "robolethe record")
        if sleep_every_s is not None and not sleep_every_s > 0:
            raise RecordError(f"sleep_every_s must be positive, got {sleep_every_s!r}")
        if not discover_s >= 0:
            raise RecordError(f"discover_s must not be negative, got {discover_s!r}")
        if domain is not None and not 0 <= domain <= 232:
            raise RecordError(f"a DDS domain is 0..232, got {domain}")
        self.path = Path(ltm)
        self.policy = Policy.load(policy)
        self.map = TopicMap.load(topic_map)
        self.only = set(topics) if topics else None
        self.domain = domain
        self.sleep_every_s = sleep_every_s
        self.idle = IdleDetector(idle_after_s) if idle_after_s is not None else None
        self.reliable = reliable
        self.discover_s = discover_s
        self.depth = depth
        self.capacity = capacity
        if release_every_s is not None and not release_every_s > 0:
            raise RecordError(f"release_every_s must be positive, got {release_every_s!r}")
        self.release_every_s = release_every_s
        self.memory: Memory | None = None
        self.report = RecordReport(self.path, self.policy.name)
        self._participant: Any = None
        self._wait: Any = None
        self._readers: list[tuple[Any, Connection, SnapshotStream]] = []
        self._seen: set[str] = set()
        self._tracker = FrameTracker(self.map.frames, self.map.layout)
        self._next_id = 1
        self._started = 0.0

    @property
    def subscribed(self) -> list[str]:
        """The ROS topics being recorded."""
        return [conn.topic for _, conn, _ in self._readers]

    # --- lifecycle -------------------------------------------------------------------------

    def __enter__(self) -> Recorder:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the memory (taking the LTM's writer lock), join the DDS domain and subscribe
        to the topics the graph offers now (waiting ``discover_s`` for them)."""
        self.memory = Memory(self.path, self.policy, capacity=self.capacity)
        try:
            self._participant = dds.participant(self.domain)
            self._wait = dds.DataWait(self._participant)
            deadline = time.monotonic() + self.discover_s
            while True:
                self._subscribe_new(dds.discover(self._participant, 0.2))
                if time.monotonic() >= deadline:
                    break
                time.sleep(0.05)
        except BaseException:
            self.memory.close()
            self.memory = None
            raise
        self._started = time.monotonic()

    def close(self) -> None:
        """Flush working memory into the LTM and leave the DDS domain (idempotent)."""
        if self.memory is not None:
            self._drain()
            self.memory.flush()
            self._finish_report()
            self.memory.close()
            self.memory = None
        self._readers = []
        self._wait = None
        self._participant = None

    # --- subscribing -----------------------------------------------------------------------

    def _wanted(self, topic: str, msgtype: str) -> bool:
        if self.only is not None and topic not in self.only:
            return False
        if topic in self.map.tf_topics() and msgtype == T.TF_MESSAGE:
            return True
        return self.map.route(topic, msgtype) is not None

    def _subscribe_new(self, offered: Iterable[tuple[str, str]]) -> None:
        fresh = []
        for topic, msgtype in offered:
            if topic in self._seen:
                continue
            self._seen.add(topic)
            msgtype = T.normalize_type(msgtype)
            try:
                wanted = self._wanted(topic, msgtype)
            except MapError as err:  # the map names the topic with another type
                text = str(err).replace("the bag records it", "the graph offers it")
                self.report.topics[topic] = TopicStats(topic, msgtype,
                                                       note=text)
                warnings.warn(f"{text}; the topic is not recorded", RecordWarning, stacklevel=2)
                continue
            if not wanted:
                self.report.topics.setdefault(topic, TopicStats(topic, msgtype, note=(
                    "not asked for (--topics)" if self.only is not None and topic not in self.only
                    else "not routed by the topic map (unsupported type or excluded)")))
                continue
            fresh.append((topic, msgtype))
        if not fresh:
            return
        graph = LiveGraph(fresh, first_id=self._next_id)
        self._next_id += len(fresh)
        stream = SnapshotStream(graph, self.map, tracker=self._tracker)  # type: ignore[arg-type]
        for conn in graph.connections:
            try:
                # a latched topic's history reaches only a transient-local reader
                latched = conn.topic in LATCHED_TOPICS
                reader = dds.open_reader(self._participant, conn.topic, conn.msgtype,
                                         reliable=self.reliable or latched, depth=self.depth,
                                         transient_local=latched, typestore=graph.typestore)
            except Exception as err:  # noqa: BLE001 - a type the typestore cannot build
                self.report.topics[conn.topic] = TopicStats(conn.topic, conn.msgtype,
                                                            note=f"type not built: {err}")
                continue
            self._readers.append((reader, conn, stream))
            self._wait.add(reader)
            self.report.topics[conn.topic] = stream.stats[conn.topic]
            self.report.received.setdefault(conn.topic, 0)

    # --- recording -------------------------------------------------------------------------

    def run(self, stop: threading.Event, duration_s: float | None = None,
            status: Callable[[RecordReport], Any] | None = None,
            status_every_s: float = 1.0) -> RecordReport:
        """Record until ``stop`` is set (or ``duration_s`` of wall time has passed).

        Args:
            status: called about every ``status_every_s`` with the report so far.
        """
        if self.memory is None:
            self.open()
        end = None if duration_s is None else time.monotonic() + duration_s
        next_sleep = (None if self.sleep_every_s is None
                      else time.monotonic() + self.sleep_every_s)
        next_discovery = time.monotonic() + REDISCOVER_S
        next_status = time.monotonic() + status_every_s
        next_release = (None if self.release_every_s is None
                        else time.monotonic() + self.release_every_s)
        while not stop.is_set():
            now = time.monotonic()
            if end is not None and now >= end:
                break
            took = self._drain()
            if next_sleep is not None and now >= next_sleep:
                self.sleep("schedule")
                next_sleep = time.monotonic() + (self.sleep_every_s or 0)
            elif self.idle is not None and self.idle.idle():
                self.sleep("idle")
            if now >= next_discovery:
                self._subscribe_new(dds.discover(self._participant, 0.0))
                next_discovery = now + REDISCOVER_S
            if status is not None and now >= next_status:
                self._finish_report()
                status(self.report)
                next_status = now + status_every_s
            if next_release is not None and now >= next_release:
                release_free_memory()
                next_release = now + (self.release_every_s or 0)
            if not took:
                # blocks until a reader holds a sample: no polling, and a message is taken
                # as soon as DDS has delivered it
                self._wait.wait(WAIT_S)
        self._drain()
        self._finish_report()
        return self.report

    def _drain(self) -> int:
        """Take what every reader holds and commit it; the number of messages taken."""
        assert self.memory is not None
        n = 0
        for reader, conn, stream in self._readers:
            samples = dds.take_cdr(reader, self.depth)
            if not samples:
                continue
            if len(samples) >= self.depth:
                self.report.overflows[conn.topic] = self.report.overflows.get(conn.topic, 0) + 1
            n += self._commit(samples, conn, stream)
        return n

    def _commit(self, samples: list[tuple[bytes, int]], conn: Connection,
                stream: SnapshotStream) -> int:
        """Convert and commit messages (CDR bytes with their source timestamps, which stand
        for a bag's log time)."""
        assert self.memory is not None
        got = 0
        for data, source_ns in samples:
            got += 1
            try:
                items = stream.convert(conn, source_ns, data)
            except Skip:
                continue
            except BagError as err:
                stream.stats[conn.topic].skipped[f"does not decode: {err}"] += 1
                continue
            for item in items:
                try:
                    self.memory.commit(item.entity, item.time_ns, item.fields)
                except RoboletheError as err:
                    stream.stats[conn.topic].skipped[str(err).split(": ", 1)[-1]] += 1
                    stream.stats[conn.topic].snapshots -= 1
                    continue
                if self.idle is not None:
                    self.idle.update(str(item.entity), item.time_ns, item.fields)
        self.report.received[conn.topic] = self.report.received.get(conn.topic, 0) + got
        return got

    def _count_lost(self) -> None:
        for reader, conn, _ in self._readers:
            self.report.lost[conn.topic] = int(reader.get_sample_lost_status().total_count)

    def sleep(self, why: str = "request") -> None:
        """Run the policy's offline pass now (working memory flushed first)."""
        from robolethe.offline.sleep import sleep

        assert self.memory is not None
        self.memory.flush()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # budget notes: the report counts the sleeps
            sleep(self.memory.store, self.policy, progress=False, reclaim=False)
        self.report.sleeps.append(why)
        if self.release_every_s is not None:
            release_free_memory()  # what the offline pass decoded and encoded is free now

    def _finish_report(self) -> None:
        if self.memory is None:
            return
        self._count_lost()
        store = self.memory.store
        # the entities' counters, not store.info(): that sums every stored blob, a cost that
        # grows with the file, and the status line asks every second
        self.report.offered, self.report.kept = store.online_counts()
        self.report.stored_bytes = store.file_size()
        self.report.seconds = time.monotonic() - self._started if self._started else 0.0
