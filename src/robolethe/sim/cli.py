"""CLI commands of the household simulator: ``simulate`` and ``preview``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from robolethe.cli_util import OutputPath, fail
from robolethe.episode import EPISODE_JSON, RAW_LTM
from robolethe.errors import RoboletheError
from robolethe.extras import require

#: What ``preview`` reads from ``episode.json`` for the sheet's title.
_PREVIEW_KEYS = ("seed", "duration_s", "n_objects", "resolution")


class ResolutionParam(click.ParamType):  # type: ignore[type-arg]  # generic in newer click
    """An image size written WIDTHxHEIGHT, e.g. 320x240."""

    name = "WxH"

    def convert(self, value: object, param: click.Parameter | None,
                ctx: click.Context | None) -> tuple[int, int]:
        if isinstance(value, tuple):
            width, height = value
            return int(width), int(height)
        text = str(value).lower().replace("×", "x")
        try:
            width, height = (int(v) for v in text.split("x"))
        except ValueError:
            self.fail(f"{value!r} is not a resolution; write WIDTHxHEIGHT, e.g. 320x240",
                      param, ctx)
        return width, height


@click.command("simulate")
@click.option("--duration", "-d", type=float, default=512.0, show_default=True,
              help="Episode length in seconds (the paper's episodes last 512 s).")
@click.option("--seed", "-s", type=click.IntRange(min=0), default=1, show_default=True,
              help="Seed of every random choice: object placement and tasks.")
@click.option("--objects", "-n", "n_objects", type=click.IntRange(1, 40), default=40,
              show_default=True,
              help="Household objects in the room (23: the paper's real-robot variant).")
# Written out, not imported from sim.tasks (that loads NumPy and the robot model):
# tests/test_sim_profiles.py checks the two lists agree.
@click.option("--profile", type=click.Choice(["household", "glimpses"]), default="household",
              show_default=True,
              help="Task mix: household (the paper's episodes) or glimpses (brief head flicks "
                   "and sweeps, objects moved often: last sightings last a few frames).")
@click.option("--output", "-o", "out_dir", type=OutputPath(file_okay=False, suffix_room=32),
              required=True,
              help="Episode directory to write (must be empty unless --force).")
@click.option("--resolution", "-r", type=ResolutionParam(), default="320x240",
              show_default=True, help="Head-camera image size.")
@click.option("--workers", "-j", type=click.IntRange(1, 64), default=2, show_default=True,
              help="Render processes (1: render in this process).")
@click.option("--force", is_flag=True, help="Replace an episode already in the directory.")
@click.option("--preview/--no-preview", default=True, show_default=True,
              help="Also write contact_sheet.png (sampled frames with their times).")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def simulate_cmd(duration: float, seed: int, n_objects: int, profile: str, out_dir: str,
                 resolution: tuple[int, int], workers: int, force: bool, preview: bool,
                 quiet: bool) -> None:
    """Generate a raw household episode: TIAGo doing chores in a 40-object room.

    The robot looks over the furniture, fetches objects and puts them elsewhere, hands
    objects to a person, watches scenes and idles at its dock. Its head camera (RGB,
    30 Hz) and state (global pose and joint positions, 100 Hz) are recorded into an LTM with
    policy "none"; the simulator's ground truth (object poses, per-frame visibility) is
    written beside it, never into the memory. The same seed gives the same episode.

    \b
    Output directory:
      raw.ltm            the memory: Vision/ImageRGB/head_camera/rgb,
                         RobotState/Localization/tiago/global_pose,
                         RobotState/Proprioception/tiago/joints
      ground_truth.npz   object poses and visible pixels per frame
      episode.json       seed, rates, objects, camera, joint names, task list, timings
      contact_sheet.png  what the robot saw (with --preview)

    \b
    Example (a reference episode; about 10 minutes on 2 cores):
      robolethe simulate --duration 512 --seed 1 --objects 40 -o data/episodes/ep1
    """
    require("sim", "robolethe simulate")
    from robolethe.sim.episode import simulate

    try:
        out = simulate(duration, seed, n_objects, Path(out_dir), resolution=resolution,
                       progress=not quiet, workers=workers, force=force,
                       contact_sheet=preview, profile=profile)
    except RoboletheError as err:
        fail(err)
    meta = json.loads((out / EPISODE_JSON).read_text())
    size = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    click.echo(f"wrote {out}: {meta['counts']['Vision/ImageRGB/head_camera/rgb']} frames, "
               f"{len(meta['tasks'])} tasks, {size / 1e6:.1f} MB, "
               f"{meta['generation']['wall_time_s']:.1f} s")


@click.command("preview")
@click.argument("episode", metavar="EPISODE|LTM", type=click.Path(exists=True))
@click.option("--frames", "-n", type=click.IntRange(1, 400), default=24, show_default=True,
              help="How many evenly spaced frames to show.")
@click.option("--columns", "-c", type=click.IntRange(1, 40), default=6, show_default=True,
              help="Frames per row.")
@click.option("--output", "-o", "out", type=OutputPath(dir_okay=False, suffix_room=0),
              default=None,
              help="PNG to write [default: EPISODE/contact_sheet.png, LTM.contact_sheet.png].")
@click.option("--entity", metavar="ENTITY",
              help="For an LTM: the image entity [default: its one image entity].")
def preview_cmd(episode: str, frames: int, columns: int, out: str | None,
                entity: str | None) -> None:
    """Write a contact sheet: sampled camera frames with their times.

    For a simulated episode folder each frame is labelled with its time and the task the
    robot was doing. Any LTM file with images (an ingested bag, say) works too: grey and
    depth frames are shown in grey, times counted from the first frame.

    \b
    Examples:
      robolethe preview data/episodes/ep1
      robolethe preview castle.ltm --entity Vision/ImageDepth/camera/depth -o depth.png
    """
    from robolethe.sim.preview import write_contact_sheet, write_ltm_contact_sheet

    try:
        if Path(episode).is_file():
            path = write_ltm_contact_sheet(episode, frames, columns, out, entity)
        elif entity is not None:
            raise RoboletheError("--entity is for an LTM file; an episode folder shows its "
                                 "head camera")
        else:
            _check_episode_meta(Path(episode))
            path = write_contact_sheet(episode, frames, columns, out)
    except RoboletheError as err:
        fail(err)
    click.echo(f"wrote {path}")


def _check_episode_meta(episode: Path) -> None:
    """Refuse a folder whose ``episode.json`` and raw LTM are not the simulator's.

    Raises:
        RoboletheError: naming the folder and what is missing or malformed.
    """
    hint = "generate one with `robolethe simulate`"
    path = episode / EPISODE_JSON
    if not (episode / RAW_LTM).is_file() or not path.is_file():
        raise RoboletheError(f"{episode} holds no episode (no {RAW_LTM} or {EPISODE_JSON}); "
                             f"{hint}")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:  # UnicodeDecodeError and JSONDecodeError included
        raise RoboletheError(f"cannot read {path}: {err}") from err
    missing = [k for k in _PREVIEW_KEYS if not isinstance(meta, dict) or k not in meta]
    if not missing:
        if not (isinstance(meta["resolution"], list) and len(meta["resolution"]) == 2):
            missing = ["a [width, height] resolution"]
        elif isinstance(meta["duration_s"], bool) or \
                not isinstance(meta["duration_s"], (int, float)):
            missing = ["a duration_s in seconds"]
    if missing:
        raise RoboletheError(f"{path} is not the simulator's (it lacks {', '.join(missing)}); "
                             f"{hint}")


COMMANDS = [simulate_cmd, preview_cmd]
