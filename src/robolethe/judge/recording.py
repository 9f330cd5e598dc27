"""Any recording as an LTM to read: an LTM file, a simulator episode folder, or a ROS bag.

``replay``, ``sweep`` and ``fidelity`` accept every kind of recording a user has. An LTM is
read as it is (read-only); an episode folder is its ``raw.ltm``; a bag (ROS 1 ``.bag``, a ROS 2
bag folder, ``.mcap``, ``.db3``) is decoded once by :func:`robolethe.io.ingest` with policy
``none`` into a temporary LTM, so that every command sees exactly the snapshots (fields,
times, stored bytes) that ``ingest`` would commit::

    with open_recording("run.mcap") as rec:
        with open_ltm(rec.ltm) as store:
            ...

Nothing here writes to the recording itself.
"""

from __future__ import annotations

import heapq
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from robolethe.ids import IDLike
from robolethe.io.atomic import TEMP_PREFIX, clean_leftovers
from robolethe.io.errors import BagError
from robolethe.snapshot import Snapshot
from robolethe.store import SQLiteReader, open_ltm

__all__ = ["BAG_SUFFIXES", "Recording", "RecordingLike", "describe_recording",
           "describe_recordings", "in_time_order", "is_bag", "open_recording", "recording_name",
           "recording_paths"]

#: File names read as bags.
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


@dataclass(frozen=True)
class Recording:
    """An opened recording.

    Attributes:
        source: the path the user gave (the first, for a bag split into several).
        kind: ``"ltm"``, ``"episode"`` or ``"bag"``.
        ltm: the LTM that holds its snapshots (a temporary one for a bag, removed on exit).
        inputs: the files the recording is made of (what an output must never replace).
    """

    source: Path
    kind: str
    ltm: Path
    inputs: tuple[Path, ...]


def is_bag(path: str | os.PathLike[str]) -> bool:
    """A ROS 1 .bag, a .mcap or .db3 file, or a ROS 2 bag folder (metadata.yaml, no raw.ltm)."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() and not (p / "raw.ltm").exists()
    return p.suffix.lower() in BAG_SUFFIXES


def describe_recording(path: str | os.PathLike[str]) -> tuple[str, Path]:
    """``(kind, the LTM or bag path)`` of a recording, without reading it.

    Raises:
        BagError: nothing is there, or it is no kind of recording robolethe reads.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such recording (an LTM, an episode folder or a ROS bag)")
    if is_bag(p):
        return "bag", p
    if p.is_dir():
        raw = p / "raw.ltm"
        if not raw.is_file():
            raise BagError(f"{p}: a folder, but neither a simulator episode (raw.ltm) nor a "
                           "ROS 2 bag (metadata.yaml)")
        return "episode", raw
    return "ltm", p


RecordingLike = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


def recording_paths(recording: RecordingLike) -> list[Path]:
    """The paths a recording is given as: one, or several bags of one split recording.

    Raises:
        BagError: none is given.
    """
    if isinstance(recording, (str, os.PathLike)):
        return [Path(recording)]
    paths = [Path(p) for p in recording]
    if not paths:
        raise BagError("no recording given")
    return paths


def describe_recordings(recording: RecordingLike, topic_map: str | Path | None = None
                        ) -> tuple[str, list[Path]]:
    """``(kind, the LTM or bag paths)`` of a recording given as one or several paths.

    Raises:
        BagError: a path is no recording; several paths that are not all bags (only a bag
            recording split into several files is read as one); a topic map for an LTM.
    """
    paths = recording_paths(recording)
    described = [describe_recording(p) for p in paths]
    kind = described[0][0]
    if len(paths) > 1 and any(k != "bag" for k, _ in described):
        raise BagError("several recordings are read as one only if all are bags (one "
                       "recording split into several files, in time order); got "
                       + ", ".join(f"{p} ({k})" for p, (k, _) in zip(paths, described,
                                                                    strict=True)))
    if topic_map is not None and kind != "bag":
        raise BagError(f"a topic map (--map) is for bags; {paths[0]} is "
                       f"{'an LTM' if kind == 'ltm' else 'an episode folder'}, whose "
                       "snapshots are entities already")
    return kind, [t for _, t in described]


def recording_name(recording: RecordingLike) -> str:
    """A recording's paths as people read them."""
    return ", ".join(str(p) for p in recording_paths(recording))


@contextmanager
def open_recording(recording: RecordingLike, *, progress: bool = False,
                   topic_map: str | Path | None = None,
                   workdir: str | os.PathLike[str] | None = None) -> Iterator[Recording]:
    """The recording as an LTM to read (module docstring).

    Args:
        recording: an LTM file, an episode folder or a bag; or several bags of one
            recording split into files, in time order.
        progress: show the bag's decoding progress.
        topic_map: the topic map for a bag (``None``: as :func:`robolethe.io.ingest`).
        workdir: where a bag's temporary LTM goes (default: the system's temporary folder);
            a killed run's folder there is removed by the next run in it.

    Raises:
        BagError: not a recording, or a bag that cannot be read.
        NotAnLTMError: a file that is neither a bag nor an LTM (when it is opened).
    """
    kind, targets = describe_recordings(recording, topic_map)
    paths = recording_paths(recording)
    source = paths[0]
    if kind != "bag":
        with open_ltm(targets[0]):  # fails now, clearly, for a file that is not an LTM
            pass
        yield Recording(source, kind, targets[0], (targets[0],))
        return
    from robolethe.io.ingest import ingest

    parent = Path(workdir) if workdir is not None else Path(tempfile.gettempdir())
    clean_leftovers(parent)
    try:
        folder = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", dir=parent))
    except OSError as err:
        raise BagError(f"cannot decode {recording_name(paths)}: no room for a temporary LTM "
                       f"in {parent}: {err.strerror or err}") from err
    try:
        ltm = folder / ((source.name.rstrip("/") or "recording") + ".ltm")
        ingest(paths, ltm, policy="none", topic_map=topic_map, ledger=False,
               progress=progress)
        yield Recording(source, kind, ltm, tuple(paths))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def in_time_order(store: SQLiteReader, entities: list[IDLike] | None = None,
                  with_data: bool = True) -> Iterator[Snapshot]:
    """Every stored snapshot of ``entities`` (default: all) merged in time order, as a robot
    committed them; one page per entity is held at a time."""
    chosen: list[IDLike] = list(store.entities()) if entities is None else entities
    streams = [store.iter_forward(e, with_data=with_data) for e in chosen]
    yield from heapq.merge(*streams, key=lambda s: s.time_ns)
