"""Commands for judging a policy on your own recordings: ``replay``, ``sweep``, ``fidelity``.

They take any recording (an LTM, an episode folder, a ROS 1 / ROS 2 / MCAP bag) and need no
ground truth. The work is imported inside the commands, so ``robolethe --help`` stays quick.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from robolethe.cli_util import OutputPath, fail
from robolethe.errors import RoboletheError

_RECORDING = ("an LTM file, a simulator episode folder, or a ROS bag (ROS 1 .bag, ROS 2 "
              "folder, .mcap, .db3)")
_MAP_HELP = ("Topic map TOML for a bag (topics → entities), or 'default'. Without it: the map "
             "robolethe embedded in the bag, else the default map.")


def _quiet_option(f: Any) -> Any:
    return click.option("-q", "--quiet", is_flag=True, help="No progress bars.")(f)


def _check_json(path: str | None, files: list[str]) -> None:
    """Refuse a JSON report that would replace one of the command's inputs or outputs."""
    if path is None:
        return
    from robolethe.io.atomic import refuse_overlap

    refuse_overlap(path, files)


def _write_json(path: str, doc: dict[str, Any]) -> None:
    from robolethe.io.atomic import atomic_output

    with atomic_output(path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


@click.command("replay")
@click.argument("recording", nargs=-1, required=True, type=click.Path())
@click.option("--policy", "-p", required=True,
              help="Forgetting policy: a preset (table1-6, budget-1pct, …), a TOML file (e.g. "
                   "from `robolethe tune`).")
@click.option("-o", "--output", "out", required=True,
              type=OutputPath(dir_okay=False, suffix_room=8), help="The new LTM to write.")
@click.option("--encoder", type=click.Path(dir_okay=False, exists=True),
              help="Trained encoder for policies that encode images (default: the newest "
                   "encoder stored in an LTM recording).")
@click.option("--fidelity", "with_fidelity", is_flag=True,
              help="Also measure how well the output stands in for the recording (as "
                   "`robolethe fidelity`).")
@click.option("--no-sleep", is_flag=True,
              help="Only the online stage; sleep the output later with `robolethe sleep`.")
@click.option("--map", "topic_map", help=_MAP_HELP)
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--no-ledger", is_flag=True, help="Do not record forgetting decisions.")
@click.option("--json", "json_path", type=OutputPath(dir_okay=False),
              help="Also write the report as JSON to this file.")
@_quiet_option
def replay_cmd(recording: tuple[str, ...], policy: str, out: str, encoder: str | None,
               with_fidelity: bool, no_sleep: bool, topic_map: str | None, overwrite: bool,
               no_ledger: bool, json_path: str | None, quiet: bool) -> None:
    """Put a recording through a policy into a new LTM, as the robot would have kept it.

    RECORDING is an LTM file, a simulator episode folder, or a ROS bag (or the bags of one
    recording split into files, in time order). Its snapshots go through the policy's
    online filters in time order (a bag through `ingest`'s own path)
    and, if the policy has offline steps or a byte budget, one `sleep`. Prints per entity the
    snapshots recorded, kept online and after the sleep, and the kept share of snapshots and
    stored bytes. The input is only read; the output appears only when complete, and its
    ledger says why each snapshot is gone.

    \b
    Examples:
      robolethe replay run.mcap --policy table1-6 -o run.t6.ltm
      robolethe replay raw.ltm --policy tuned.toml -o kept.ltm --fidelity
      robolethe replay data/episodes/ep1 -p table1-16 --encoder wae.model -o ep1.t16.ltm
      robolethe replay run_0.bag run_1.bag -p table1-6 -o run.t6.ltm   # a split recording
    """
    from robolethe.judge.replay import replay
    from robolethe.policy import Policy

    try:
        loaded = Policy.load(policy)  # once, here: replay and its sleep use this one
        if not no_sleep:  # the encoder's extra before any work, not at the sleep
            loaded.check_extras("robolethe replay")
        _check_json(json_path, [*recording, out])
        report = replay(list(recording), out, loaded, encoder=encoder, overwrite=overwrite,
                        ledger=not no_ledger, fidelity=with_fidelity, topic_map=topic_map,
                        offline=not no_sleep, progress=not quiet)
        if json_path:
            _write_json(json_path, report.to_json())
    except RoboletheError as err:
        fail(err)
    click.echo(report.summary())


@click.command("sweep")
@click.argument("recording", nargs=-1, required=True, type=click.Path())
@click.option("--param", "params", multiple=True, required=True, metavar="[MATCH:]MECH.KEY=V,..",
              help="A parameter and its values, e.g. Vision:similarity.d_min=5,10,25 "
                   "(MECH: frequency, similarity, decay; MATCH: the part of the hierarchy, "
                   "default every entity). Repeat for a grid.")
@click.option("--policy", "-p", default="none", show_default=True,
              help="The base policy the parameters change (a preset or a TOML file).")
@click.option("--one-at-a-time", is_flag=True,
              help="Vary one parameter at a time (the others as in the base policy) instead "
                   "of every combination.")
@click.option("-o", "--output", "out", type=OutputPath(file_okay=False, suffix_room=12),
              help="Folder for sweep.json, sweep.md and sweep.png "
                   "[default: reports/sweep/<recording name>].")
@click.option("--map", "topic_map", help=_MAP_HELP)
@click.option("--json", "as_json", is_flag=True, help="Print the JSON instead of the table.")
@_quiet_option
def sweep_cmd(recording: tuple[str, ...], params: tuple[str, ...], policy: str, one_at_a_time: bool,
              out: str | None, topic_map: str | None, as_json: bool, quiet: bool) -> None:
    """What a policy keeps of a recording for many parameter values, in one pass.

    RECORDING is an LTM file, an episode folder or a ROS bag (or the bags of one recording
    split into files, in time order). It is decoded once, and every entity's snapshots are
    read once and judged by one filter chain per value (the chain a memory runs): a further
    value costs a filter pass over frames already decoded, not a decode. Prints per value and
    entity the kept snapshots and stored bytes and their shares, and writes them as a table,
    JSON and a plot. Decay (offline) is applied as a first `sleep` would; the encoding and
    latent steps, storage tiers and byte budgets are not (replay those).

    \b
    Examples:
      robolethe sweep run.mcap --param similarity.d_min=5,10,25,50,100
      robolethe sweep raw.ltm --param Vision:similarity.d_min=25,50,100 \\
          --param Vision:frequency.delta_wait_ms=0,100,200 -o reports/sweep/run
      robolethe sweep ep1/ -p table1-6 --one-at-a-time \\
          --param Vision:similarity.d_min=25,100 --param decay.a_min=1.5,2
    """
    from robolethe.extras import require
    from robolethe.judge.sweep import sweep, write_outputs

    require("plots", "robolethe sweep")  # sweep.png
    folder = Path(out) if out else Path("reports") / "sweep" / (
        Path(recording[0]).name.rstrip("/") or "recording")
    try:
        for given in map(Path, recording):
            if given.is_dir() and (given.resolve() == folder.resolve()
                                   or given.resolve() in folder.resolve().parents):
                raise RoboletheError(f"-o {folder}: the report would go into the recording "
                                     f"{given}, which sweep only reads; choose another folder")
        result = sweep(list(recording), list(params), policy, one_at_a_time=one_at_a_time,
                       topic_map=topic_map, progress=not quiet)
        paths = write_outputs(result, folder)
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(result.to_json(), indent=2))
        return
    click.echo(result.summary())
    click.echo(f"wrote {', '.join(map(str, paths))}")


@click.command("fidelity")
@click.argument("original", type=click.Path())
@click.argument("kept", type=click.Path())
@click.option("--entity", "entities", multiple=True,
              help="Measure only this entity or part of the hierarchy (repeatable).")
@click.option("--json", "json_path", type=OutputPath(dir_okay=False),
              help="Also write the report as JSON to this file.")
@_quiet_option
def fidelity_cmd(original: str, kept: str, entities: tuple[str, ...], json_path: str | None,
                 quiet: bool) -> None:
    """How well a kept memory stands in for its recording, without ground truth.

    ORIGINAL is the recording and KEPT what was kept of it (each an LTM, an episode folder
    or a bag; typically `replay`'s input and output). For every forgotten snapshot, its
    distance to the kept snapshot at or before it (what `at_or_before` answers), in the
    filters' metrics: MSE and cosine distance on images, position (m) and yaw (°) on poses,
    Euclidean and MSE on other vectors; median, p95 and max per entity, and how old the
    stand-in is. Kept frames stored lossy or as latents are measured against the recording
    too. For poses also the error of the kept trajectory (kept poses interpolated) at every
    recorded time.

    \b
    Examples:
      robolethe fidelity run.mcap run.t6.ltm
      robolethe fidelity raw.ltm kept.ltm --entity RobotState --json fidelity.json
    """
    from robolethe.judge.fidelity import fidelity

    try:
        _check_json(json_path, [original, kept])
        report = fidelity(original, kept, entities=list(entities) or None,
                          progress=not quiet)
        if json_path:
            _write_json(json_path, report.to_json())
    except RoboletheError as err:
        fail(err)
    click.echo(report.summary())


COMMANDS = [replay_cmd, sweep_cmd, fidelity_cmd]
