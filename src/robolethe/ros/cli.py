"""``robolethe record`` and ``robolethe play``: a memory beside a running ROS 2 graph.

DDS, the recorder and the player are imported inside the commands, so ``robolethe --help``
loads none of them.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import click

from robolethe.cli_util import FiniteFloat, OutputPath, fail, human_bytes
from robolethe.errors import RoboletheError


def _duration(value: str | None, option: str) -> float | None:
    if value is None:
        return None
    from robolethe.budget import parse_duration

    try:
        seconds = parse_duration(value, option)
    except RoboletheError as err:
        raise click.BadParameter(str(err), param_hint=option) from None
    if seconds <= 0:
        raise click.BadParameter(f"must be positive, got {value!r}", param_hint=option)
    return seconds


@contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event set by Ctrl-C (SIGINT) or SIGTERM, so the command stops cleanly."""
    stop = threading.Event()

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _status_line(report: Any) -> None:
    """One line on a terminal, rewritten each second; nothing when stderr is not one."""
    if not sys.stderr.isatty():
        return
    received = sum(report.received.values())
    rate = received / max(report.seconds, 1e-9)
    lost = sum(report.lost.values())
    share = report.kept / report.offered if report.offered else 0.0
    text = (f"\rrecord: {received} msgs ({rate:.0f}/s), kept "
            f"{100 * share:.1f} % of {report.offered}, {human_bytes(report.stored_bytes)}, "
            f"{len(report.sleeps)} sleeps" + (f", {lost} LOST" if lost else ""))
    click.echo(text[:200].ljust(80), err=True, nl=False)


@click.command("record")
@click.option("-o", "--output", "ltm", required=True,
              type=OutputPath(dir_okay=False, suffix_room=8),
              help="The LTM to record into (created, or appended to if it exists).")
@click.option("-p", "--policy", default="none", show_default=True,
              help="A preset name or a policy TOML file.")
@click.option("--map", "topic_map", type=click.Path(dir_okay=False, exists=True),
              help="Topic map TOML (as for ingest; default: the default map).")
@click.option("--topics", "topics", multiple=True, metavar="TOPIC",
              help="Record only this topic (repeatable).")
@click.option("--domain", type=click.IntRange(0, 232),
              help="DDS domain (default: $ROS_DOMAIN_ID, else 0).")
@click.option("--sleep-every", metavar="DURATION",
              help='Run the policy\'s offline pass this often ("10 min", "1 h").')
@click.option("--sleep-when-idle", is_flag=True,
              help="Run the offline pass when the robot is idle: every RobotState entity "
                   "(odometry, poses, joints) unchanged for --idle-after.")
@click.option("--idle-after", default="30 s", show_default=True, metavar="DURATION",
              help="How long the robot must be still to count as idle.")
@click.option("--duration", metavar="DURATION", help="Stop after this long (default: Ctrl-C).")
@click.option("--reliable", is_flag=True,
              help="Subscribe reliably (matches only reliable publishers; default best "
                   "effort, which matches every publisher).")
@click.option("--discover", "discover_s", type=FiniteFloat(min=0), default=2.0,
              show_default=True, help="Seconds to wait at the start for the graph's topics.")
@click.option("--serve", "serve_name", metavar="NAME",
              help="Also serve the memory under NAME while recording (gRPC, as `robolethe "
                   "serve`): the viewer's --connect and robolethe.connect query it live.")
@click.option("--dry-run", is_flag=True,
              help="Print the topics the graph offers and where each would go; record nothing.")
@click.option("-q", "--quiet", is_flag=True, help="No status line, only the summary.")
def record_cmd(ltm: str, policy: str, topic_map: str | None, topics: tuple[str, ...],
               domain: int | None, sleep_every: str | None, sleep_when_idle: bool,
               idle_after: str, duration: str | None, reliable: bool, discover_s: float,
               serve_name: str | None, dry_run: bool, quiet: bool) -> None:
    """Record a running ROS 2 graph into an LTM, forgetting online as the robot runs.

    Joins the DDS domain directly (ROS 2's names and types on the wire; no ROS install
    needed), subscribes to every topic the topic map routes (or --topics), converts each
    message as `ingest` does, and commits it through the policy's online filters. The
    policy's offline pass runs --sleep-every, or --sleep-when-idle. Ctrl-C or SIGTERM
    flushes working memory and prints a summary. $CYCLONEDDS_URI configures DDS (network
    interfaces, discovery) as for any Cyclone DDS program.

    \b
    Examples:
      robolethe record -o robot.ltm -p budget-1pct --sleep-every "10 min"
      robolethe record -o robot.ltm --dry-run              # what the graph offers
      robolethe record -o robot.ltm --topics /camera/image_raw --topics /odom --duration 60s
    """
    from robolethe.extras import require

    try:
        require("ros", "robolethe record")
    except RoboletheError as err:
        fail(err)
    every = _duration(sleep_every, "--sleep-every")
    idle = _duration(idle_after, "--idle-after") if sleep_when_idle else None
    limit = _duration(duration, "--duration")
    if dry_run:
        _dry_run(topic_map, domain, discover_s)
        return
    from robolethe.ros.recorder import Recorder

    try:
        recorder = Recorder(ltm, policy, topic_map=topic_map, topics=topics or None,
                            domain=domain, sleep_every_s=every, idle_after_s=idle,
                            reliable=reliable, discover_s=discover_s)
    except RoboletheError as err:
        fail(err)
    server = None
    with _stop_on_signals() as stop:
        try:
            recorder.open()
            if serve_name is not None:
                server = _serve(serve_name, recorder)
            if not recorder.subscribed and not quiet:
                click.echo("warning: no topic of the graph is recorded yet (none seen, or "
                           "none routed by the map); waiting for publishers", err=True)
            # the status line only where it is shown (not under systemd or a launch file)
            shown = not quiet and sys.stderr.isatty()
            recorder.run(stop, limit, status=_status_line if shown else None)
        except RoboletheError as err:
            recorder.close()
            fail(err)
        finally:
            recorder.close()  # flushes working memory into the LTM
            if server is not None:
                server.stop()  # the memory is closed already: it only stops serving
    if not quiet and sys.stderr.isatty():
        click.echo("", err=True)
    click.echo(recorder.report.summary())


def _serve(name: str, recorder: Any) -> Any:
    from robolethe.extras import require
    from robolethe.server.auth import check_server_token, load_token
    from robolethe.server.memory_server import MemoryServer

    require("server", "robolethe record --serve")
    server = MemoryServer(name, recorder.memory, check_server_token(load_token()))
    address = server.start()
    click.echo(f"serving {name} at {address}", err=True)
    return server


def _dry_run(topic_map: str | None, domain: int | None, discover_s: float) -> None:
    import time

    from robolethe.io import types as T
    from robolethe.io.topicmap import TopicMap
    from robolethe.ros import dds

    tmap = TopicMap.load(topic_map)
    participant = dds.participant(domain)
    deadline = time.monotonic() + max(discover_s, 0.5)
    seen: dict[str, str] = {}
    while time.monotonic() < deadline:
        seen.update(dict(dds.discover(participant, 0.2)))
        time.sleep(0.05)
    lines = [f"# the live graph (domain {domain if domain is not None else 'from ROS_DOMAIN_ID'}"
             f"): {len(seen)} topics; map from {tmap.origin}; edit and use with --map"]
    for topic, msgtype in sorted(seen.items()):
        msgtype = T.normalize_type(msgtype)
        if topic in tmap.tf_topics() and msgtype == T.TF_MESSAGE:
            target = "TF frame pairs of the map"
        elif (route := tmap.route(topic, msgtype)) is None:
            target = "not recorded (unsupported type, excluded or not in the map)"
        else:
            target = (str(route.entity) if route.entity is not None
                      else "an image entity (named from its first frame)")
        lines.append(f"#   {topic} [{msgtype}] → {target}")
    full = tmap.explicit([(t, T.normalize_type(m), None) for t, m in sorted(seen.items())])
    click.echo("\n".join(lines) + "\n\n" + full.to_toml())


@click.command("play")
@click.argument("ltm", type=click.Path(exists=True))
@click.option("--rate", type=FiniteFloat(min=0), default=1.0, show_default=True,
              help="Playback speed (2: twice as fast; 0: as fast as possible).")
@click.option("--loop", is_flag=True, help="Start again at the end (until Ctrl-C).")
@click.option("--clock", is_flag=True, help="Also publish /clock (for use_sim_time nodes).")
@click.option("--topics", "entities", multiple=True, metavar="ENTITY",
              help="Only this entity or part of the hierarchy (repeatable), e.g. Vision.")
@click.option("--domain", type=click.IntRange(0, 232),
              help="DDS domain (default: $ROS_DOMAIN_ID, else 0).")
def play_cmd(ltm: str, rate: float, loop: bool, clock: bool, entities: tuple[str, ...],
             domain: int | None) -> None:
    """Publish what an LTM kept as ROS 2 topics, at the recorded pace.

    Every kept snapshot goes out on its original topic and type (from the LTM's embedded
    map, as `export` writes them), so RViz, Foxglove or other nodes see the memory as the
    robot saw the world: images kept lossy on <topic>/compressed, latent-only ones recalled
    on <topic>/reconstructed. Ctrl-C stops.

    \b
    Examples:
      robolethe play robot.ltm --clock
      robolethe play robot.ltm --rate 4 --topics Vision --loop
    """
    from robolethe.extras import require

    try:
        require("ros", "robolethe play")
    except RoboletheError as err:
        fail(err)
    from robolethe.ros.player import play

    with _stop_on_signals() as stop:
        try:
            report = play(ltm, rate=rate, loop=loop, clock=clock,
                          entities=list(entities) or None, domain=domain, stop=stop)
        except RoboletheError as err:
            fail(err)
    click.echo(report.summary())


COMMANDS = [record_cmd, play_cmd]

__all__ = ["COMMANDS", "play_cmd", "record_cmd"]
