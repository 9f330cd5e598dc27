"""``robolethe publish`` and the ``robolethe fleet`` command group."""

from __future__ import annotations

import json
from typing import Any

import click

from robolethe.cli_util import TIME, describe_value, fail, human_bytes
from robolethe.errors import RoboletheError
from robolethe.extras import require

_ENDPOINT = click.option(
    "--endpoint", envvar="AWS_ENDPOINT_URL", metavar="URL",
    help="S3-compatible server for s3:// stores (e.g. http://127.0.0.1:9000) "
         "[env AWS_ENDPOINT_URL]; credentials from the usual AWS_* variables.")
_STORE_HELP = "s3://BUCKET/PREFIX or file:///ABSOLUTE/FOLDER"


def _open(uri: str, endpoint: str | None, create: bool = False) -> Any:
    from robolethe.fleet.store import FleetStore

    return FleetStore(uri, endpoint=endpoint, create=create)


@click.command("publish")
@click.argument("ltm", type=click.Path(dir_okay=False, exists=True))
@click.option("--store", "-s", "uri", required=True, help=f"The fleet store: {_STORE_HELP}.")
@click.option("--robot", "-r", required=True, help="This robot's name in the fleet.")
@_ENDPOINT
@click.option("--pose-entity", metavar="ID",
              help="Entity whose `pose` field is stored with each latent (default: the first "
                   "RobotState/Localization entity with a pose).")
@click.option("--no-compact", is_flag=True,
              help="Leave forgotten rows in the object store until `fleet compact`.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def publish_cmd(ltm: str, uri: str, robot: str, endpoint: str | None, pose_entity: str | None,
                no_compact: bool, as_json: bool, quiet: bool) -> None:
    """Publish what a robot's LTM keeps into the fleet store, incrementally.

    Sends only what the store lacks (new snapshots, new latents, snapshots whose stored
    bytes changed) and deletes what the robot forgot, then compacts so that the forgotten
    bytes leave the object store. A retry after a crash duplicates nothing. The LTM is only
    read; its robot may keep recording.

    \b
    Example:
      robolethe publish robot.ltm --store s3://site/fleet --robot tiago-1 --endpoint \\
          http://127.0.0.1:9000
    """
    require("fleet", "robolethe publish")
    from tqdm import tqdm

    from robolethe.fleet.publish import publish

    try:
        store = _open(uri, endpoint, create=True)
        with tqdm(desc=f"publish {robot}", unit="snap", disable=quiet) as bar:
            report = publish(ltm, store, robot, pose_entity=pose_entity,
                             compact=not no_compact, progress=bar.update)
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(report.to_json(), indent=2))
        return
    seconds = report.total_seconds
    rate = report.uploaded_bytes / seconds / 1e6 if seconds > 0 else 0.0
    click.echo(f"{ltm} -> {uri} as {robot}: {report.uploaded} new, {report.updated} changed, "
               f"{report.unchanged} unchanged, {report.deleted} forgotten snapshots; "
               f"{report.latents_uploaded} new latents, {report.latents_deleted} forgotten")
    click.echo(f"sent {human_bytes(report.uploaded_bytes)} in {seconds:.2f} s "
               f"({rate:.1f} MB/s)")
    if report.compaction is not None:
        click.echo(f"compacted: {human_bytes(report.compaction.total_bytes_removed)} of old "
                   "versions and forgotten rows removed from the store")


@click.group("fleet")
def fleet_group() -> None:
    """Ask a fleet store: robots, last sightings, similar snapshots; compact it.

    STORE is s3://BUCKET/PREFIX (with --endpoint for an S3-compatible server) or
    file:///ABSOLUTE/FOLDER, filled by `robolethe publish`.

    \b
    Example:
      robolethe fleet last-seen s3://site/fleet Vision/ImageRGB/head_camera/rgb
    """


@fleet_group.command("robots")
@click.argument("uri", metavar="STORE")
@_ENDPOINT
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def robots_cmd(uri: str, endpoint: str | None, as_json: bool) -> None:
    """The robots that published, with what the store holds of each.

    \b
    Example:
      robolethe fleet robots file:///srv/fleet
    """
    require("fleet", "robolethe fleet")
    try:
        rows = sorted(_open(uri, endpoint).iter_rows(
            "robots", ["key", "source", "published_ns", "snapshots", "nbytes", "latents"]),
            key=lambda r: r["key"])
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    import datetime

    click.echo(f"{'robot':<24} {'snapshots':>10} {'bytes':>10} {'latents':>8}  last publish (UTC)")
    for r in rows:
        when = datetime.datetime.fromtimestamp(r["published_ns"] / 1e9, datetime.UTC)
        click.echo(f"{r['key']:<24} {r['snapshots']:>10} {human_bytes(r['nbytes']):>10} "
                   f"{r['latents']:>8}  {when:%Y-%m-%d %H:%M:%S}")


@fleet_group.command("info")
@click.argument("uri", metavar="STORE")
@_ENDPOINT
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def info_cmd(uri: str, endpoint: str | None, as_json: bool) -> None:
    """Each dataset's rows, versions, fragments and pending deletions.

    After a compaction every dataset has one version and no deletion file: nothing a robot
    forgot is left in the object store.

    \b
    Example:
      robolethe fleet info file:///srv/fleet
    """
    require("fleet", "robolethe fleet")
    try:
        stats = _open(uri, endpoint).stats()
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps([s.to_json() for s in stats], indent=2))
        return
    click.echo(f"{'dataset':<16} {'rows':>10} {'versions':>9} {'fragments':>10} "
               f"{'deletion files':>15}")
    for s in stats:
        click.echo(f"{s.name:<16} {s.rows:>10} {s.versions:>9} {s.fragments:>10} "
                   f"{s.deletion_files:>15}")


def _robots(robot: tuple[str, ...]) -> list[str] | None:
    return list(robot) if robot else None


@fleet_group.command("last-seen")
@click.argument("uri", metavar="STORE")
@click.argument("entity")
@click.option("--before", type=TIME, help="Newest at or before this time (default: newest).")
@click.option("--robot", "-r", multiple=True, help="Only this robot (repeatable).")
@_ENDPOINT
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def last_seen_cmd(uri: str, entity: str, before: int | None, robot: tuple[str, ...],
                  endpoint: str | None, as_json: bool) -> None:
    """Each robot's newest snapshot of ENTITY (at or before --before), newest first.

    \b
    Example:
      robolethe fleet last-seen file:///srv/fleet Vision/ImageRGB/head_camera/rgb \\
          --before 120s --robot tiago-1 --robot tiago-2
    """
    require("fleet", "robolethe fleet")
    from robolethe.fleet.query import last_seen

    try:
        hits = last_seen(_open(uri, endpoint), entity, before, _robots(robot))
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps([{"robot": h.robot, "entity": str(h.id), "time_ns": h.time_ns}
                               for h in hits], indent=2))
        return
    if not hits:
        click.echo(f"no robot holds a snapshot of {entity}"
                   + ("" if before is None else f" at or before {before} ns"))
        return
    for h in hits:
        click.echo(f"{h.robot:<24} {h.snapshot_id}")


@fleet_group.command("query")
@click.argument("uri", metavar="STORE")
@click.argument("entity")
@click.option("--before", type=TIME, help="Newest snapshot at or before TIME, any robot.")
@click.option("--at", type=TIME, help="Snapshot nearest to TIME, any robot.")
@click.option("--after", type=TIME, help="Oldest snapshot at or after TIME, any robot.")
@click.option("--range", "range_", type=(TIME, TIME),
              help="All snapshots from A to B (inclusive), every robot, in time order.")
@click.option("--robot", "-r", multiple=True, help="Only this robot (repeatable).")
@click.option("--no-data", is_flag=True, help="Times only, without field data.")
@click.option("--limit", type=click.IntRange(min=1), default=50, show_default=True,
              help="At most this many snapshots for --range.")
@_ENDPOINT
@click.option("--json", "as_json", is_flag=True, help="Print JSON lines.")
def query_cmd(uri: str, entity: str, before: int | None, at: int | None, after: int | None,
              range_: tuple[int, int] | None, robot: tuple[str, ...], no_data: bool,
              limit: int, endpoint: str | None, as_json: bool) -> None:
    """The Timeline across robots: ENTITY's newest snapshot (or at or before, nearest to,
    at or after a time, or a range) among the robots' published memories.

    TIME is integer nanoseconds or a number with a unit (12.5s, 300ms, 2min).

    \b
    Example:
      robolethe fleet query file:///srv/fleet \\
          RobotState/Localization/tiago/global_pose --before 60s --robot tiago-1 \\
          --robot tiago-2
    """
    require("fleet", "robolethe fleet")
    from robolethe.fleet.query import FleetSnapshot, FleetTimeline

    if sum(x is not None for x in (before, at, after, range_)) > 1:
        fail("use at most one of --before, --at, --after, --range")
    if range_ is not None and range_[0] > range_[1]:
        fail(f"--range {range_[0]} {range_[1]}: the start is after the end")
    found: list[FleetSnapshot | None]
    try:
        fleet = FleetTimeline(_open(uri, endpoint), _robots(robot))
        data = not no_data
        total = 1
        if range_ is not None:
            span = [s for s in fleet.range(entity, range_[0], range_[1], with_data=False)
                    if isinstance(s, FleetSnapshot)]
            total = len(span)
            found = list(fleet.load(entity, span[:limit]) if data else span[:limit])
        elif before is not None:
            found = [fleet.at_or_before(entity, before, data)]
        elif at is not None:
            found = [fleet.nearest(entity, at, data)]
        elif after is not None:
            found = [fleet.at_or_after(entity, after, data)]
        else:
            found = [fleet.latest(entity, data)]
    except RoboletheError as err:
        fail(err)
    hits = [s for s in found if s is not None]
    if not hits:
        click.echo("no snapshot matches", err=True)
        return
    for snap in hits:
        who = snap.robot
        if as_json:
            click.echo(json.dumps({"robot": who, "id": str(snap.snapshot_id),
                                   "time_ns": snap.time_ns,
                                   "fields": None if snap.fields is None else {
                                       k: describe_value(v) for k, v in snap.fields.items()}}))
            continue
        click.echo(f"{who:<20} {snap.snapshot_id}  t={snap.time_ns / 1e9:.3f} s")
        for name, value in (snap.fields or {}).items():
            fidelity = snap.fidelity(name)
            click.echo(f"    {name}: {describe_value(value)}"
                       + ("" if fidelity == "raw" else f"  [{fidelity}]"))
    if range_ is not None and total > len(hits):
        click.echo(f"... {total - len(hits)} more (raise --limit)", err=True)


@fleet_group.command("similar")
@click.argument("uri", metavar="STORE")
@click.argument("ref", metavar="ROBOT/ENTITY@T")
@click.option("-k", "k", type=click.IntRange(1, 10_000), default=10, show_default=True,
              help="How many neighbours.")
@click.option("--robot", "-r", multiple=True, help="Only among this robot's (repeatable).")
@_ENDPOINT
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def similar_cmd(uri: str, ref: str, k: int, robot: tuple[str, ...], endpoint: str | None,
                as_json: bool) -> None:
    """Snapshots like this one: the nearest latents (cosine distance) across the fleet.

    ROBOT/ENTITY@T names a published snapshot that has a latent (a sleep encoded it); each
    answer shows its robot, time and the robot's pose then.

    \b
    Example:
      robolethe fleet similar file:///srv/fleet \\
          tiago-1/Vision/ImageRGB/head_camera/rgb@1700000000000000000 -k 5
    """
    require("fleet", "robolethe fleet")
    from robolethe.fleet.query import parse_snapshot_ref, similar

    try:
        like = parse_snapshot_ref(ref)
        hits = similar(_open(uri, endpoint), like=like, k=k, robots=_robots(robot))
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps([h.to_json() for h in hits], indent=2))
        return
    for h in hits:
        pose = "" if h.pose is None else "  pose " + " ".join(f"{v:.3f}" for v in h.pose)
        click.echo(f"{h.distance:.5f}  {h.robot}/{h.entity}@{h.time_ns}{pose}")


@fleet_group.command("compact")
@click.argument("uri", metavar="STORE")
@_ENDPOINT
@click.option("--prune-unverified", is_flag=True,
              help="Also delete files of uploads that crashed before committing. Only while "
                   "no robot publishes: a running upload's files look the same.")
def compact_cmd(uri: str, endpoint: str | None, prune_unverified: bool) -> None:
    """Remove deleted rows and old versions from every dataset (publish does this itself
    after forgetting, unless --no-compact).

    \b
    Example:
      robolethe fleet compact s3://site/fleet --endpoint http://127.0.0.1:9000
    """
    require("fleet", "robolethe fleet")
    try:
        report = _open(uri, endpoint).compact(prune_unverified=prune_unverified)
    except RoboletheError as err:
        fail(err)
    click.echo(f"{uri}: removed {sum(report.versions_removed.values())} old versions, "
               f"{human_bytes(report.total_bytes_removed)}")


COMMANDS = [publish_cmd, fleet_group]
