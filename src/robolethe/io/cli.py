"""Bag commands: ``ingest``, ``export``, ``filter``.

rosbags and the converters are imported inside the commands, so ``robolethe --help`` does not
load them.
"""

from __future__ import annotations

import json
import sys
from typing import TYPE_CHECKING, Any

import click

from robolethe.cli_util import OutputPath, fail
from robolethe.errors import RoboletheError
from robolethe.io.errors import BagError

if TYPE_CHECKING:
    from robolethe.io.ingest import IngestReport
    from robolethe.memory import OutOfOrder

_MAP_HELP = ("Topic map TOML (topics → entities), or 'default'. Without it: the map robolethe "
             "embedded in the bag when it wrote it, else the default map.")


def _progress(flag: bool | None) -> bool:
    return sys.stderr.isatty() if flag is None else flag


def _split(values: tuple[str, ...]) -> list[str]:
    return [v for value in values for v in value.split(",") if v]


def _routes(bag_path: str, topic_map: str | None, unknown: str | None) -> str:
    """The map a bag would be read with, and where each of its topics goes."""
    import contextlib

    from robolethe.io.convert import Skip
    from robolethe.io.reader import BagReader
    from robolethe.io.stream import SnapshotStream, resolve_map

    with BagReader(bag_path) as bag:
        tmap = resolve_map(bag, topic_map)
        if unknown is not None:
            tmap = tmap.with_unknown(unknown)
        stream = SnapshotStream(bag, tmap)
        # An image topic's entity depends on its pixels: decode its first message.
        unnamed = [c for c in stream.selected
                   if (d := stream.decoder(c)) is not None and d.entity is None]
        waiting = {c.topic for c in unnamed}
        for conn, receive_ns, data in bag.messages(unnamed):
            if conn.topic in waiting:
                with contextlib.suppress(Skip):
                    stream.convert(conn, receive_ns, data)
                waiting.discard(conn.topic)
            if not waiting:
                break
        entities = {t: d.entity for t, d in stream.decoders.items()}
        types = {c.topic: c.msgtype for c in bag.connections}
        lines = [f"# {bag.name}: map from {tmap.origin}, every topic of the bag listed; edit "
                 "and use with --map (docs/guide/real_bags.md: Topic maps)"]
        for topic, st in sorted(stream.stats.items()):
            entity = entities.get(topic)
            if st.note:
                target = f"not ingested: {st.note}"
            elif entity is not None:
                target = str(entity)
            elif st.entity:  # TF: the tree's edges and the map's frame pairs
                target = st.entity
            else:
                target = "an image entity (its first message did not decode)"
            lines.append(f"#   {topic} [{st.msgtype}] → {target}")
        full = tmap.explicit([(t, types[t], entities.get(t)) for t in sorted(types)])
        return "\n".join(lines) + "\n\n" + full.to_toml()


@click.command("ingest")
@click.argument("bags", nargs=-1, required=True, type=click.Path())
@click.option("-o", "--output", "ltm", required=True,
              type=OutputPath(dir_okay=False, suffix_room=8), help="The LTM to write.")
@click.option("--policy", "-p", default="none", show_default=True,
              help="Forgetting policy: a preset (table1-1 … table1-16, none) or a TOML file.")
@click.option("--map", "topic_map", help=_MAP_HELP)
@click.option("--unknown", type=click.Choice(["skip", "raw"]),
              help="Unsupported message types: skip them, or store their bytes raw "
                   "(overrides the map).")
@click.option("--on-out-of-order", type=click.Choice(["drop", "raise"]), default="drop",
              show_default=True,
              help="A message not newer than its entity's newest: drop it (counted and in the "
                   "ledger) or stop with an error.")
@click.option("--append", is_flag=True, help="Add to an existing LTM.")
@click.option("--overwrite", is_flag=True, help="Replace an existing LTM.")
@click.option("--no-ledger", is_flag=True, help="Do not record forgetting decisions.")
@click.option("--dry-run", is_flag=True,
              help="Only print the map and where each topic of the first bag would go.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: when stderr is a terminal).")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def ingest_cmd(bags: tuple[str, ...], ltm: str, policy: str, topic_map: str | None,
               unknown: str | None, on_out_of_order: OutOfOrder, append: bool, overwrite: bool,
               no_ledger: bool, dry_run: bool, progress: bool | None, as_json: bool) -> None:
    """Put ROS bags through a forgetting policy into an LTM.

    BAGS are ROS 1 .bag files, ROS 2 bag folders (SQLite3 or MCAP storage) or .mcap/.db3
    files, read one after the other. Topics become memory entities by the topic map:
    sensor_msgs/Image (rgb8, bgr8, mono8, 16UC1, …), CompressedImage, CameraInfo (kept on
    change), JointState, LaserScan, PointCloud2, Imu, NavSatFix, PoseStamped,
    PoseWithCovarianceStamped, Odometry, vision_msgs Detection2DArray/3DArray,
    DiagnosticArray, std_msgs scalars, and the TF tree (every transform of /tf and
    /tf_static, one entity per frame pair) with the map's frame pairs composed from it
    (fields: docs/guide/streams.md). Unsupported types are skipped (or stored raw with
    --unknown raw); the report says which.

    The LTM is written under a temporary name and appears only when every bag was read:
    a truncated or corrupt bag leaves nothing behind.

    \b
    Examples:
      robolethe ingest run.bag -o run.ltm --policy table1-6
      robolethe ingest rosbag2_2026_12_01/ -o run.ltm --map topics.toml
      robolethe ingest run.mcap -o x.ltm --dry-run > topics.toml   # a map to edit
    """
    from robolethe.io.ingest import ingest

    if append and overwrite:
        raise click.UsageError("--append and --overwrite contradict each other: --append "
                               "adds to the existing LTM, --overwrite replaces it; give one")
    try:
        if dry_run:
            click.echo(_routes(bags[0], topic_map, unknown))
            return
        report = ingest(list(bags), ltm, policy=policy, topic_map=topic_map, unknown=unknown,
                        on_out_of_order=on_out_of_order, append=append, overwrite=overwrite,
                        ledger=not no_ledger, progress=_progress(progress))
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(_ingest_json(report), indent=2))
    else:
        click.echo(report.summary())


def _ingest_json(report: IngestReport) -> dict[str, Any]:
    return {"ltm": str(report.ltm), "bags": report.bags, "maps": report.maps,
            "messages": report.messages, "bytes": report.bytes, "seconds": report.seconds,
            "kept": report.kept, "offered": report.offered,
            "out_of_order": report.out_of_order,
            "topics": {t: {"msgtype": s.msgtype, "entity": s.entity, "messages": s.messages,
                           "snapshots": s.snapshots, "skipped": dict(s.skipped),
                           "note": s.note} for t, s in report.topics.items()}}


@click.command("export")
@click.argument("source", type=click.Path())
@click.option("-o", "--output", "out", required=True, type=OutputPath(suffix_room=12),
              help="The bag: NAME.mcap (one ROS 2 MCAP file), NAME.bag (ROS 1), NAME.db3, or a "
                   "folder name (ROS 2 bag folder).")
@click.option("--entity", "entities", multiple=True,
              help="Export only this entity or part of the hierarchy (repeatable), e.g. Vision.")
@click.option("--joint-names", help="Comma-separated joint names for JointState, when neither "
                                    "the LTM nor episode.json has them.")
@click.option("--tf/--no-tf", default=True, show_default=True,
              help="Also publish a planar global pose as TF map → base_footprint.")
@click.option("--storage", type=click.Choice(["mcap", "sqlite3"]), default="mcap",
              show_default=True, help="Storage of a ROS 2 bag folder.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: when stderr is a terminal).")
def export_cmd(source: str, out: str, entities: tuple[str, ...], joint_names: str | None,
               tf: bool, storage: str, overwrite: bool, progress: bool | None) -> None:
    """Write the snapshots an LTM kept as a bag (Foxglove, ros2 bag, rosbags open it).

    SOURCE is an LTM file or an episode folder (raw.ltm + episode.json, as the simulator
    writes them). Entities ingested from a bag go back to their topic and message type,
    with their header stamps, frames, sequence numbers and log times as recorded; the TF
    tree as TFMessages on /tf and /tf_static, CameraInfo beside each of its camera's
    images. Others are typed by their fields (images → sensor_msgs/Image, joint positions →
    JointState, [x, y, yaw] poses → PoseStamped + TF). Images decoded from a latent
    (keep_raw = false) go to <topic>/reconstructed, apart from recorded ones. MCAP output
    has zstd-compressed chunks. The bag carries the topic map that ingests it back into the
    same entities (/robolethe/map).

    \b
    Examples:
      robolethe export data/episodes/ep1 -o ep1.mcap
      robolethe export run.ltm -o kept.bag --entity Vision
    """
    from robolethe.io.export import export

    names = [n.strip() for n in joint_names.split(",")] if joint_names else None
    try:
        report = export(source, out, entities=list(entities) or None, joint_names=names, tf=tf,
                        storage=storage, overwrite=overwrite, progress=_progress(progress))
    except RoboletheError as err:
        fail(err)
    click.echo(report.summary())


@click.command("filter")
@click.argument("source", metavar="IN", type=click.Path())
@click.argument("out", metavar="OUT", type=OutputPath(suffix_room=16))
@click.option("--policy", "-p", required=True,
              help="Forgetting policy: a preset (table1-1 … table1-16) or a TOML file.")
@click.option("--topics", "topics", multiple=True,
              help="Judge only these topics (repeatable or comma-separated; fnmatch patterns "
                   "allowed). All other topics pass through untouched.")
@click.option("--map", "topic_map", help=_MAP_HELP)
@click.option("--unknown", type=click.Choice(["skip", "raw"]),
              help="Unsupported types: pass through (skip) or judge them by time (raw).")
@click.option("--on-out-of-order", type=click.Choice(["drop", "raise"]), default="drop",
              show_default=True, help="A message not newer than its entity's newest.")
@click.option("--no-ledger", is_flag=True, help="Do not write OUT.ledger.csv.")
@click.option("--storage", type=click.Choice(["mcap", "sqlite3"]),
              help="Storage of a ROS 2 bag folder output (default: the input's).")
@click.option("--overwrite", is_flag=True, help="Replace an existing output and ledger.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: when stderr is a terminal).")
def filter_cmd(source: str, out: str, policy: str, topics: tuple[str, ...],
               topic_map: str | None, unknown: str | None, on_out_of_order: OutOfOrder,
               no_ledger: bool, storage: str | None, overwrite: bool,
               progress: bool | None) -> None:
    """Filter a bag by content with a forgetting policy, streaming.

    Each message of a mapped topic (images, joint states, poses, odometry, scans, clouds, …)
    is judged by the policy's online filters exactly as ingest would; kept messages are
    copied byte for byte, forgotten ones left out. Other topics (and /tf) pass through
    untouched. Memory stays bounded, so bags larger than RAM are fine. OUT has IN's kind
    (.bag for a ROS 1 input). Every decision goes to OUT.ledger.csv
    (topic,receive_ns,entity,time_ns,mechanism,score,threshold,kept,note). OUT and the ledger
    appear only when complete.

    \b
    Examples:
      robolethe filter run.mcap run.small.mcap --policy table1-6
      robolethe filter run.bag small.bag -p table1-2 --topics /xtion/rgb/image_raw
    """
    from robolethe.io.filter import filter_bag

    try:
        report = filter_bag(source, out, policy, topics=_split(topics) or None,
                            topic_map=topic_map, unknown=unknown,
                            on_out_of_order=on_out_of_order, ledger=not no_ledger,
                            storage=storage, overwrite=overwrite, progress=_progress(progress))
    except (RoboletheError, BagError) as err:
        fail(err)
    click.echo(report.summary())


COMMANDS = [ingest_cmd, export_cmd, filter_cmd]
