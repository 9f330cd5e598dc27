"""Play an LTM back onto a ROS 2 graph: what the memory kept, as topics again.

The messages are the ones ``export`` writes into a bag (the same code builds them,
:func:`robolethe.io.export.write_into`): every kept snapshot on its original topic and type
from the LTM's embedded map, images kept lossy as ``<topic>/compressed``, latent-only ones
recalled as images on ``<topic>/reconstructed``. :class:`DDSSink` takes the place of the
bag writer and publishes each message over DDS at its recorded pace (``rate`` × real time,
as ``ros2 bag play`` does), with ``/clock`` on request.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robolethe.io import types as T
from robolethe.io.export import ExportReport, write_into
from robolethe.ros import dds

__all__ = ["CLOCK_TOPIC", "DDSSink", "PlayReport", "play"]

#: Where simulated time goes (rosgraph_msgs/msg/Clock), for nodes with use_sim_time.
CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


@dataclass
class _Topic:
    """A topic the sink publishes: what the export code calls its connection."""

    id: int
    topic: str
    msgtype: str
    writer: Any


class PlayStopped(Exception):
    """The player was asked to stop (internal: ends the export loop early)."""


class DDSSink:
    """Publishes the messages ``write_into`` hands it, paced by their times.

    Args:
        participant: the DDS participant to publish from.
        rate: playback speed (2.0: twice as fast); ``0`` publishes as fast as possible.
        clock: also publish ``/clock`` with each message's time.
        stop: when set, the next message raises :class:`PlayStopped`.
    """

    def __init__(self, participant: Any, rate: float = 1.0, clock: bool = False,
                 stop: threading.Event | None = None) -> None:
        self.participant = participant
        self.rate = rate
        self.typestore = T.ros2_typestore()
        self.path = Path("dds")
        self.messages = 0
        self.bytes = 0
        self.per_topic: dict[str, int] = {}
        self._topics: list[_Topic] = []
        self._start_wall: float | None = None
        self._start_ns = 0
        self._stop = stop or threading.Event()
        self._clock = self._writer(CLOCK_TOPIC, CLOCK_TYPE, False) if clock else None

    def _writer(self, topic: str, msgtype: str, latching: bool) -> _Topic:
        for known in self._topics:
            if known.topic == topic and known.msgtype == msgtype:
                return known
        writer = dds.open_writer(self.participant, topic, msgtype, reliable=True,
                                 transient_local=latching, depth=100 if not latching else 1,
                                 typestore=self.typestore)
        made = _Topic(len(self._topics) + 1, topic, msgtype, writer)
        self._topics.append(made)
        return made

    # --- what write_into calls (the bag writer's interface) ---------------------------------

    def add_topic(self, topic: str, msgtype: str, latching: bool = False) -> _Topic:
        return self._writer(topic, msgtype, latching)

    def add_defined(self, topic: str, msgtype: str, msgdef: str, rihs01: str) -> _Topic:
        """A topic of a type the LTM stored raw, with its definition from the LTM."""
        from rosbags.typesys import get_types_from_msg

        if msgtype not in self.typestore.fielddefs:
            self.typestore.register(get_types_from_msg(msgdef, msgtype))
        return self._writer(topic, msgtype, False)

    def write_msg(self, conn: _Topic, time_ns: int, msg: Any) -> None:
        self.write(conn, time_ns, self.typestore.serialize_cdr(msg, conn.msgtype))

    def write(self, conn: _Topic, time_ns: int, data: bytes | memoryview) -> None:
        if self._stop.is_set():
            raise PlayStopped
        self._pace(time_ns)
        if self._clock is not None:
            clock = self.typestore.types[CLOCK_TYPE](
                clock=self.typestore.types["builtin_interfaces/msg/Time"](
                    sec=time_ns // 1_000_000_000, nanosec=time_ns % 1_000_000_000))
            dds.write_cdr(self._clock.writer, self.typestore.serialize_cdr(clock, CLOCK_TYPE))
        dds.write_cdr(conn.writer, data)
        self.messages += 1
        self.bytes += len(data)
        self.per_topic[conn.topic] = self.per_topic.get(conn.topic, 0) + 1

    def _pace(self, time_ns: int) -> None:
        if self._start_wall is None:
            self._start_wall, self._start_ns = time.monotonic(), time_ns
            return
        if self.rate <= 0:
            return
        due = self._start_wall + (time_ns - self._start_ns) / 1e9 / self.rate
        wait = due - time.monotonic()
        if wait > 0:
            self._stop.wait(wait)


@dataclass
class PlayReport:
    """What a playback published."""

    source: Path
    messages: int
    bytes: int
    per_topic: dict[str, int]
    seconds: float
    loops: int
    stopped: bool
    export: ExportReport

    def summary(self) -> str:
        lines = [f"played {self.source}: {self.messages} messages ({self.bytes} bytes) in "
                 f"{self.seconds:.1f} s" + (f", {self.loops} loops" if self.loops > 1 else "")
                 + (" (stopped)" if self.stopped else "")]
        lines += [f"  {topic}: {n}" for topic, n in sorted(self.per_topic.items())]
        return "\n".join(lines)


def play(source: str | Path, *, rate: float = 1.0, loop: bool = False, clock: bool = False,
         entities: list[str] | None = None, domain: int | None = None,
         stop: threading.Event | None = None, wait_for_subscribers_s: float = 1.0
         ) -> PlayReport:
    """Publish an LTM's kept snapshots as ROS 2 topics (see the module docstring).

    Args:
        source: an LTM, or an episode folder.
        rate: playback speed; ``0``: as fast as possible.
        loop: start again at the end, until ``stop`` is set.
        clock: publish ``/clock`` too.
        entities: only these entities (IDs or prefixes, as for ``export``).
        domain: the DDS domain (default: ``ROS_DOMAIN_ID``, else 0).
        stop: set it to stop (Ctrl-C in the CLI).
        wait_for_subscribers_s: how long to let subscribers match before the first message.

    Raises:
        robolethe.io.BagError: the source is unusable or holds nothing to play.
        robolethe.extras.MissingExtraError: the ``ros`` extra (cyclonedds) is missing.
    """
    from robolethe.extras import require

    require("ros", "robolethe play")
    if not rate >= 0:
        raise ValueError(f"rate must not be negative, got {rate!r}")
    stop = stop or threading.Event()
    participant = dds.participant(domain)
    start = time.monotonic()
    loops = 0
    sink = DDSSink(participant, rate, clock, stop)
    report = ExportReport(Path(str(source)))
    stopped = False
    while True:
        sink._start_wall = None
        if loops == 0 and wait_for_subscribers_s > 0:
            _announce(sink, source, entities, report, stop, wait_for_subscribers_s)
        try:
            write_into(sink, source, report, entities=entities)
        except PlayStopped:
            stopped = True
        loops += 1
        if stopped or not loop or stop.is_set():
            stopped = stopped or stop.is_set()
            break
    return PlayReport(Path(str(source)), sink.messages, sink.bytes, dict(sink.per_topic),
                      time.monotonic() - start, loops, stopped, report)


def _announce(sink: DDSSink, source: str | Path, entities: list[str] | None,
              report: ExportReport, stop: threading.Event, wait_s: float) -> None:
    """Create the writers before the first message, and let subscribers match them (a
    reliable, volatile writer sends nothing to a reader that has not matched yet)."""
    probe = _Announcer(sink)
    try:
        write_into(probe, source, ExportReport(report.out), entities=entities)
    except _Announced:
        pass
    stop.wait(wait_s)


class _Announced(Exception):
    pass


class _Announcer:
    """Passes the topics to the sink and stops at the first message."""

    def __init__(self, sink: DDSSink) -> None:
        self.sink = sink
        self.typestore = sink.typestore
        self.path = sink.path

    def add_topic(self, topic: str, msgtype: str, latching: bool = False) -> _Topic:
        return self.sink.add_topic(topic, msgtype, latching)

    def add_defined(self, topic: str, msgtype: str, msgdef: str, rihs01: str) -> _Topic:
        return self.sink.add_defined(topic, msgtype, msgdef, rihs01)

    def write_msg(self, conn: _Topic, time_ns: int, msg: Any) -> None:
        raise _Announced

    def write(self, conn: _Topic, time_ns: int, data: bytes | memoryview) -> None:
        raise _Announced
