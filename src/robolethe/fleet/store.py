"""The fleet store: many robots' memories in Lance datasets on object storage (or a folder).

One store is a URI (``s3://bucket/site`` or ``file:///srv/fleet``) holding one Lance
dataset per table below. Every robot publishes into the same datasets, so a fleet query is
one scan or one vector search, not one per robot. Each row's ``key`` names it uniquely
(``robot/entity@t``), which makes every upload a ``merge_insert`` on ``key``: a retried or
repeated upload updates the rows it already wrote instead of duplicating them.

Datasets (each row also has ``key``, and the per-robot ones ``robot`` and ``entity``):

- ``snapshots``, one row per stored snapshot: t, nbytes, and its fields' names, codecs and
  blobs as the LTM stores them (PNG, zlib, raw; scalars as JSON);
- ``latents_d{D}``, one row per latent vector of dimension D: t, field, encoder (content
  hash), vector, and the robot's pose at t;
- ``entities``: the field schema (JSON), the LTM's counters and time span;
- ``ledger``: per mechanism and verdict, how many decisions and their first and last time;
- ``encoders``: per content hash, kind, dim, config and weights;
- ``robots``: source LTM, last publish (wall clock), totals.

Lance deletes are soft (a deletion file masks the rows; old versions keep the data files):
:meth:`FleetStore.compact` rewrites fragments with deleted rows and removes every version
but the newest, so forgotten bytes leave the object store.
"""

from __future__ import annotations

import datetime
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robolethe.fleet.errors import FleetError, require_extra
from robolethe.ids import NAME_PATTERN

if TYPE_CHECKING:
    from lance import LanceDataset

__all__ = ["META_DATASETS", "CompactReport", "DatasetStats", "FleetStore", "check_robot",
           "latents_name", "quote", "snapshot_key"]

#: The datasets every publish writes besides the snapshots and latents.
META_DATASETS = ("entities", "ledger", "encoders", "robots")
_LATENTS = re.compile(r"^latents_d([0-9]+)$")
#: Compaction merges small fragments up to this many rows: a fragment that reached it is
#: not rewritten again (Lance's default, 1 Mi rows, would rewrite the growing fragment on
#: every compaction), and a scan opens few files.
TARGET_ROWS = 16384
#: A publish compacts a dataset that has gathered more fragments than this.
FRAGMENT_LIMIT = 32
#: Options that keep an unreachable endpoint from retrying for minutes (overridable).
_QUICK_FAIL = {"connect_timeout": "5s", "client_max_retries": "3",
               "client_retry_timeout": "30s"}


def check_robot(name: str) -> str:
    """A robot's name, checked: letters, digits, ``_ . -`` (as one level of a MemoryID).

    Raises:
        FleetError: anything else (it would be ambiguous in row keys and filters).
    """
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise FleetError(f"{name!r} is not a robot name: use letters, digits, '_', '.' and "
                         "'-' only")
    return name


def snapshot_key(robot: str, entity: str, time_ns: int) -> str:
    """The row key of a robot's snapshot: ``robot/entity@t`` (unique in the fleet)."""
    return f"{robot}/{entity}@{int(time_ns)}"


def latents_name(dim: int) -> str:
    """The dataset holding latent vectors of dimension ``dim``."""
    return f"latents_d{int(dim)}"


def quote(text: str) -> str:
    """A SQL string literal for Lance filters (names are checked, but quote anyway)."""
    return "'" + text.replace("'", "''") + "'"


def _schemas() -> dict[str, Any]:
    import pyarrow as pa

    return {
        "snapshots": pa.schema([
            ("key", pa.string()), ("robot", pa.string()), ("entity", pa.string()),
            ("t", pa.int64()), ("nbytes", pa.int64()), ("fields", pa.list_(pa.string())),
            ("codecs", pa.list_(pa.string())), ("blobs", pa.list_(pa.large_binary()))]),
        "entities": pa.schema([
            ("key", pa.string()), ("robot", pa.string()), ("entity", pa.string()),
            ("schema", pa.string()), ("offered", pa.int64()), ("kept_online", pa.int64()),
            ("forgotten_offline", pa.int64()), ("stored", pa.int64()),
            ("stored_nbytes", pa.int64()), ("offered_nbytes", pa.int64()),
            ("first_ns", pa.int64()), ("last_ns", pa.int64())]),
        "ledger": pa.schema([
            ("key", pa.string()), ("robot", pa.string()), ("entity", pa.string()),
            ("mechanism", pa.string()), ("kept", pa.bool_()), ("decisions", pa.int64()),
            ("first_ns", pa.int64()), ("last_ns", pa.int64())]),
        "encoders": pa.schema([
            ("key", pa.string()), ("kind", pa.string()), ("dim", pa.int64()),
            ("config", pa.string()), ("weights", pa.large_binary())]),
        "robots": pa.schema([
            ("key", pa.string()), ("source", pa.string()), ("published_ns", pa.int64()),
            ("snapshots", pa.int64()), ("nbytes", pa.int64()), ("latents", pa.int64())]),
    }


def latents_schema(dim: int) -> Any:
    """The Arrow schema of ``latents_d{dim}``."""
    import pyarrow as pa

    return pa.schema([
        ("key", pa.string()), ("robot", pa.string()), ("entity", pa.string()),
        ("t", pa.int64()), ("field", pa.string()), ("encoder", pa.string()),
        ("vector", pa.list_(pa.float32(), int(dim))), ("pose", pa.list_(pa.float64()))])


@dataclass(frozen=True)
class DatasetStats:
    """What one dataset holds and how much of it is history (``robolethe fleet info``)."""

    name: str
    rows: int
    versions: int
    fragments: int
    deletion_files: int

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "rows": self.rows, "versions": self.versions,
                "fragments": self.fragments, "deletion_files": self.deletion_files}


@dataclass
class CompactReport:
    """What :meth:`FleetStore.compact` did, per dataset."""

    fragments_removed: dict[str, int] = field(default_factory=dict)
    fragments_added: dict[str, int] = field(default_factory=dict)
    versions_removed: dict[str, int] = field(default_factory=dict)
    bytes_removed: dict[str, int] = field(default_factory=dict)

    @property
    def total_bytes_removed(self) -> int:
        return sum(self.bytes_removed.values())

    def to_json(self) -> dict[str, Any]:
        return {"fragments_removed": self.fragments_removed,
                "fragments_added": self.fragments_added,
                "versions_removed": self.versions_removed,
                "bytes_removed": self.bytes_removed}


def _storage_options(uri: str, endpoint: str | None,
                     options: Mapping[str, str] | None) -> dict[str, str]:
    if not uri.startswith("s3://"):
        return dict(options or {})
    opts = dict(_QUICK_FAIL)
    endpoint = endpoint or os.environ.get("AWS_ENDPOINT_URL") or None
    if endpoint:
        if not re.match(r"^https?://[^/\s]+", endpoint):
            raise FleetError(f"{endpoint!r} is not an endpoint URL (http://HOST:PORT or "
                             "https://HOST)")
        opts["aws_endpoint"] = endpoint
        if endpoint.startswith("http://"):
            opts["allow_http"] = "true"
        opts["aws_region"] = (os.environ.get("AWS_REGION") or os.environ.get("AWS_DEFAULT_REGION")
                              or "us-east-1")
    opts.update(options or {})
    return opts


def parse_uri(uri: str) -> str:
    """The store's root as Lance reads it: ``s3://bucket/prefix`` or an absolute folder.

    Raises:
        FleetError: not ``s3://BUCKET[/PREFIX]`` or ``file:///PATH``.
    """
    if not isinstance(uri, str):
        raise FleetError(f"{uri!r} is not a fleet store URI")
    m = re.fullmatch(r"s3://([a-z0-9][a-z0-9.\-]{1,61}[a-z0-9])(/[^\s]*)?", uri)
    if m:
        prefix = (m.group(2) or "").strip("/")
        return f"s3://{m.group(1)}" + (f"/{prefix}" if prefix else "")
    if uri.startswith("file://"):
        path = uri[len("file://"):]
        if not path.startswith("/"):
            raise FleetError(f"{uri!r}: a file URI needs an absolute path (file:///srv/fleet)")
        return str(Path(path))
    raise FleetError(f"{uri!r} is not a fleet store URI: give s3://BUCKET/PREFIX (with "
                     "--endpoint for an S3-compatible server) or file:///ABSOLUTE/FOLDER")


class FleetStore:
    """A fleet store at a URI (see the module docstring for its datasets).

    Args:
        uri: ``s3://bucket/prefix`` or ``file:///absolute/folder``.
        endpoint: an S3-compatible server (``http://127.0.0.1:9000``); default
            ``$AWS_ENDPOINT_URL``, else AWS itself. Credentials come from the usual AWS
            variables or ``storage_options``.
        storage_options: Lance object-store options (``aws_access_key_id``, ``timeout``, ...).
        create: publishing creates missing datasets; queries (``False``) never write.
            A store opened for queries reads each dataset at the version it first opens
            (one consistent view, and no version lookup per query); :meth:`refresh` moves
            it to the newest.

    Raises:
        FleetError: a bad URI, the fleet extra missing, or (``create=False``) no store there.
    """

    def __init__(self, uri: str, *, endpoint: str | None = None,
                 storage_options: Mapping[str, str] | None = None, create: bool = False) -> None:
        require_extra()
        self.uri = uri
        self.root = parse_uri(uri)
        self.storage_options = _storage_options(self.root, endpoint, storage_options)
        self.create = create
        self._schemas = _schemas()
        self._opened: dict[str, LanceDataset] = {}
        if not create and self.dataset("robots") is None:
            raise FleetError(f"{uri}: no fleet store here (nothing published yet?)")

    def __repr__(self) -> str:
        return f"FleetStore({self.uri!r})"

    # --- datasets ------------------------------------------------------------------------

    def _uri(self, name: str) -> str:
        return f"{self.root}/{name}.lance"

    def refresh(self) -> None:
        """Read the newest version of every dataset from now on (a query store)."""
        self._opened.clear()

    def dataset(self, name: str) -> LanceDataset | None:
        """The newest version of a dataset (a query store: the version it first opened), or
        ``None`` if it does not exist yet.

        Raises:
            FleetError: the object store cannot be reached or the dataset is damaged.
        """
        got = self._opened.get(name)
        if got is not None:
            return got
        got = self._open(name)
        if got is not None and not self.create:
            self._opened[name] = got
        return got

    def _open(self, name: str) -> LanceDataset | None:
        import lance

        if not self.root.startswith("s3://") and not Path(self._uri(name)).exists():
            return None
        try:
            return lance.dataset(self._uri(name), storage_options=self.storage_options)
        except ValueError as err:
            if "not found" in str(err).lower() or "does not exist" in str(err).lower():
                return None
            raise FleetError(f"{self._uri(name)}: {_one_line(err)}") from err
        except (OSError, RuntimeError) as err:
            raise FleetError(f"{self._uri(name)}: {_one_line(err)}") from err

    def ensure(self, name: str, schema: Any = None) -> LanceDataset:
        """The dataset, created empty first if missing.

        Several robots may publish their first time at once. Lance commits a create as an
        ``Overwrite``, which its conflict resolution retries at the next version: a creator
        that lost the race would then wipe what the winner has written since. So the create
        is committed with no retry (``max_retries=0``): exactly one creator wins, the others
        fail and open the winner's dataset.

        Raises:
            FleetError: the store is read-only here, or the object store refused.
        """
        import lance
        from lance import LanceOperation

        got = self.dataset(name)
        if got is not None:
            return got
        if not self.create:
            raise FleetError(f"{self.uri}: the store has no {name} dataset")
        schema = schema if schema is not None else self._schemas[name]
        if not self.root.startswith("s3://"):
            Path(self.root).mkdir(parents=True, exist_ok=True)
        try:
            return lance.LanceDataset.commit(self._uri(name), LanceOperation.Overwrite(schema, []),
                                             max_retries=0, storage_options=self.storage_options)
        except (OSError, ValueError, RuntimeError) as err:
            got = self.dataset(name)  # another publisher created it meanwhile
            if got is not None:
                return got
            hint = (" (does the bucket exist, and may these credentials write to it?)"
                    if self.root.startswith("s3://") else "")
            raise FleetError(f"{self._uri(name)}: cannot create{hint}: "
                             f"{_one_line(err)}") from err

    def latent_dims(self) -> list[int]:
        """Dimensions of the latent datasets present (from the encoders published)."""
        enc = self.scan("encoders", ["dim"])
        return sorted({int(d) for d in enc.column("dim").to_pylist()}) if enc is not None else []

    def scan(self, name: str, columns: Sequence[str] | None = None,
             where: str | None = None) -> Any:
        """``to_table`` of a dataset (``None`` if it does not exist).

        Raises:
            FleetError: the scan failed.
        """
        ds = self.dataset(name)
        if ds is None:
            return None
        try:
            return ds.to_table(columns=list(columns) if columns is not None else None,
                               filter=where)
        except (OSError, ValueError, RuntimeError) as err:
            raise FleetError(f"{self._uri(name)}: {_one_line(err)}") from err

    def _commit(self, name: str, schema: Any, what: str,
                work: Callable[[LanceDataset], object]) -> None:
        """Run ``work`` on the newest version of the dataset; open it again and retry when
        a compaction elsewhere removed the version it read (its manifest or files gone) or a
        concurrent commit conflicted. Nothing was committed by a failed try."""
        for attempt in range(_TRIES):
            ds = self.ensure(name, schema)  # never let a write create: see ensure
            try:
                work(ds)
                return
            except (OSError, ValueError, RuntimeError) as err:
                if attempt == _TRIES - 1 or not _transient(err):
                    raise FleetError(f"{self._uri(name)}: {what} failed: "
                                     f"{_one_line(err)}") from err
                time.sleep(0.2 * (attempt + 1))

    def append(self, name: str, table: Any, *, schema: Any = None) -> None:
        """Add rows the caller knows are new (one atomic Lance commit).

        Cheaper than :meth:`upsert`, whose join reads every key of the dataset: a publish
        appends what its difference found missing, and a retry's difference finds it there.

        Raises:
            FleetError: the commit failed (nothing of it is visible).
        """
        import lance

        self._commit(name, schema, "upload", lambda ds: lance.write_dataset(
            table, ds, mode="append", storage_options=self.storage_options))

    def upsert(self, name: str, table: Any, *, schema: Any = None,
               replace_robot: str | None = None) -> None:
        """Insert rows, or update those whose ``key`` exists (one atomic Lance commit).

        Args:
            replace_robot: also delete this robot's rows that ``table`` does not hold (so the
                robot's rows become exactly ``table``).

        Raises:
            FleetError: the commit failed (nothing of it is visible).
        """
        def merge(ds: LanceDataset) -> object:
            builder = ds.merge_insert("key").when_matched_update_all().when_not_matched_insert_all()
            if replace_robot is not None:
                builder = builder.when_not_matched_by_source_delete(
                    f"robot = {quote(replace_robot)}")
            return builder.execute(table)

        self._commit(name, schema, "upload", merge)

    def delete_keys(self, name: str, keys: Iterable[str], chunk: int = 500) -> int:
        """Delete rows by key (soft until :meth:`compact`). Returns how many keys were asked."""
        wanted = list(keys)
        for start in range(0, len(wanted), chunk):
            predicate = "key IN (" + ", ".join(quote(k) for k in wanted[start:start + chunk]) + ")"

            def delete(ds: LanceDataset, predicate: str = predicate) -> object:
                return ds.delete(predicate)

            self._commit(name, None, "delete", delete)
        return len(wanted)

    def names(self) -> list[str]:
        """The datasets present, snapshots and latents first."""
        names = ["snapshots", *[latents_name(d) for d in self.latent_dims()], *META_DATASETS]
        return [n for n in names if self.dataset(n) is not None]

    # --- compaction: forgotten bytes leave the store ------------------------------------

    def fragmented(self, limit: int = FRAGMENT_LIMIT) -> list[str]:
        """Datasets with more than ``limit`` fragments (each scan opens every fragment)."""
        out = []
        for name in self.names():
            ds = self._open(name)
            if ds is not None and len(ds.get_fragments()) > limit:
                out.append(name)
        return out

    def compact(self, names: Sequence[str] | None = None,
                prune_unverified: bool = False) -> CompactReport:
        """Rewrite fragments holding deleted rows, then remove every version but the newest.

        After it, no data file of the store holds a deleted row, so the bytes of what a robot
        forgot are gone from the object store.

        Args:
            names: datasets to compact (default: all present).
            prune_unverified: also delete files no version refers to at all (left by an upload
                that crashed before its commit). Only safe while nothing else writes to the
                store: a running upload's files look the same. Without it, Lance deletes
                them once they are 7 days old.

        Raises:
            FleetError: the object store refused.
        """
        report = CompactReport()
        self.refresh()
        for name in names if names is not None else self.names():
            ds = self._open(name)
            if ds is None:
                continue
            try:
                metrics = ds.optimize.compact_files(
                    target_rows_per_fragment=TARGET_ROWS, materialize_deletions=True,
                    materialize_deletions_threshold=0.0)
                report.fragments_removed[name] = int(metrics.fragments_removed)
                report.fragments_added[name] = int(metrics.fragments_added)
                ds = self._open(name)
                assert ds is not None
                stats = ds.cleanup_old_versions(older_than=datetime.timedelta(0),
                                                delete_unverified=prune_unverified,
                                                error_if_tagged_old_versions=False)
                report.versions_removed[name] = int(stats.old_versions)
                report.bytes_removed[name] = int(stats.bytes_removed)
            except (OSError, ValueError, RuntimeError) as err:
                raise FleetError(f"{self._uri(name)}: compaction failed: "
                                 f"{_one_line(err)}") from err
        self.refresh()
        return report

    def stats(self) -> list[DatasetStats]:
        """Rows, versions, fragments and pending deletion files of each dataset."""
        out = []
        for name in self.names():
            ds = self.dataset(name)
            if ds is None:
                continue
            try:
                fragments = ds.get_fragments()
                deletions = sum(1 for f in fragments if f.metadata.deletion_file is not None)
                out.append(DatasetStats(name, int(ds.count_rows()), len(ds.versions()),
                                        len(fragments), deletions))
            except (OSError, ValueError, RuntimeError) as err:
                raise FleetError(f"{self._uri(name)}: {_one_line(err)}") from err
        return out

    def iter_rows(self, name: str, columns: Sequence[str], where: str | None = None,
                  ) -> Iterator[dict[str, Any]]:
        """Rows of a scan as dicts (small results: metadata tables)."""
        table = self.scan(name, columns, where)
        if table is not None:
            yield from table.to_pylist()


#: Tries of a commit whose version was removed or that conflicted (see FleetStore._commit).
_TRIES = 4


def _transient(err: BaseException) -> bool:
    """A failure another writer caused, which a fresh try does not meet again."""
    text = str(err).lower()
    return any(w in text for w in ("failed to read manifest", "conflict", "preempted",
                                   "retryable", "not found"))


def _one_line(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())[:500]
