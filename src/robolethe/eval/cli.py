"""``robolethe experiment`` and ``robolethe detector-check``."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import click

from robolethe.cli_util import FiniteFloat, OutputPath, fail
from robolethe.episode import is_episode
from robolethe.errors import RoboletheError
from robolethe.extras import require
from robolethe.machine import describe

#: Table I has rows 1 to 16.
N_ROWS = 16
#: What ``detector-check`` reads from an episode's ground truth.

REFERENCE = [(Path("data/episodes/ep1"), 1), (Path("data/episodes/ep2"), 2),
             (Path("data/episodes/ep3"), 3)]
QUICK = [(Path("data/episodes/quick1"), 1), (Path("data/episodes/quick2"), 2)]
QUICK_DURATION_S = 60.0
#: Coarse grids for --curves --quick (cosine values that keep something on rendered views).
CURVE_QUICK_GRIDS = {
    "frequency": (200.0, 800.0, 3200.0),
    "mse": (50.0, 200.0, 800.0),
    "cosine": (0.002, 0.01, 0.05),
    "decay": (1.3, 1.679, 2.1),
    "latent": (0.05, 0.1, 0.3),
}
QUICK_GRIDS = {
    "frequency": (200.0, 800.0, 3200.0),
    "mse": (50.0, 200.0, 800.0),
    "cosine": (0.02, 0.1, 0.3),
    "decay": (1.3, 1.679, 2.1),
    "latent": (0.05, 0.1, 0.3),
}


def ensure_episodes(dirs: Sequence[tuple[Path, int]], duration_s: float, objects: int = 40,
                    log: Callable[[str], Any] = click.echo, progress: bool = True
                    ) -> list[Path]:
    """Render the episodes that are missing (a rerun reuses what is there)."""
    from robolethe.sim import simulate

    out = []
    for directory, seed in dirs:
        if not is_episode(directory):
            log(f"rendering {directory} ({duration_s:g} s, seed {seed}) ...")
            # An incomplete folder (an interrupted render) is replaced, never half-used.
            simulate(duration_s, seed, objects, directory, progress=progress, force=True)
        out.append(directory)
    return out


def ensure_encoder(episodes: Sequence[Path], path: Path, steps: int | None,
                   log: Callable[[str], Any] = click.echo, progress: bool = True
                   ) -> tuple[Any, dict[str, Any]]:
    """Train the Deep Episodic Memory autoencoder once on the episodes' frames (reused)."""
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    if path.exists():
        model = TrainedEncoder.load(path)
        log(f"reusing encoder {path} ({model.content_hash[:12]})")
        return model, dict(model.train_info)
    config = WAEConfig() if steps is None else WAEConfig(steps=steps)
    log(f"training the encoder on up to {config.max_frames} frames ({config.steps} steps) ...")
    model = train_on_episodes(list(episodes), config, progress=progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return model, dict(model.train_info)


def _check_episode(directory: Path, ground_truth: bool = False) -> None:
    """:func:`robolethe.eval.experiment.check_episode`, imported when a command runs."""
    from robolethe.eval.experiment import check_episode

    check_episode(directory, ground_truth)


@click.command("experiment")
@click.argument("episodes", nargs=-1, type=click.Path(file_okay=False))
@click.option("-o", "--out", type=OutputPath(file_okay=False, suffix_room=96),
              default="reports/experiment",
              show_default=True, help="Where report.md, results.json and the plots go.")
@click.option("--quick", is_flag=True,
              help=f"Two {QUICK_DURATION_S:g} s episodes and coarse grids (minutes, not hours).")
@click.option("--rows", default="1-16", show_default=True,
              help="Table I rows to run, e.g. 1-5 or 2,6,16.")
@click.option("--tolerance", type=FiniteFloat(min=0, min_open=True), default=0.5,
              show_default=True, help="Metres within which an answer counts as correct.")
@click.option("--encoder", "encoder_path", type=OutputPath(dir_okay=False, suffix_room=4),
              help="Trained encoder to use (default: OUT/encoder.model, trained if missing).")
@click.option("--encoder-steps", type=click.IntRange(min=0),
              help="Training steps if the encoder is trained here.")
@click.option("--end-to-end/--staged", default=None,
              help="Rerun each row's chosen setting end to end (replay + one sleep with vacuum) "
                   "for its reported figures, or report the staged sweep run. Default: "
                   "end to end with --quick, staged otherwise (saves an hour on 512 s episodes).")
@click.option("--jobs", "-j", type=click.IntRange(1, 16), default=1, show_default=True,
              help="Episodes run in parallel processes (each holds one episode, ~4 GB, in RAM).")
@click.option("--curves", is_flag=True,
              help="Accuracy-storage curves and the held-out protocol: every method over its "
                   "grid (uniform, reservoir, Table I rows, --policy extras), asked where it "
                   "last saw each object every --every seconds; writes curves.png, curves.md, "
                   "results.json.")
@click.option("--train", "train_eps", multiple=True, type=click.Path(file_okay=False),
              help="Training episode (repeatable; --curves): parameters are chosen on these "
                   "only. Default: EPISODES, else the reference episodes.")
@click.option("--test", "test_eps", multiple=True, type=click.Path(file_okay=False),
              help="Test episode (repeatable; --curves): the chosen parameters are reported "
                   "here, beside uniform at the same bytes.")
@click.option("--every", type=FiniteFloat(min=0, min_open=True), default=10.0,
              show_default=True, help="Seconds between query times (--curves).")
@click.option("--sleep-every", type=FiniteFloat(min=0, min_open=True), default=60.0,
              show_default=True,
              help="Episode seconds between sleeps of policies with offline steps (--curves).")
@click.option("--policy", "policies", multiple=True,
              help="Extra policy (preset or TOML, e.g. budget-1pct) measured as its own method "
                   "(repeatable; --curves).")
@click.option("--ray", "ray_address", metavar="ADDRESS",
              help="Run each episode as a Ray task instead of a local process (fleet extra): "
                   "local, auto, HOST:PORT or ray://HOST:PORT; merged as with -j.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def experiment_cmd(episodes: tuple[str, ...], out: str, quick: bool, rows: str,
                   tolerance: float, encoder_path: str | None, encoder_steps: int | None,
                   end_to_end: bool | None, jobs: int, curves: bool,
                   train_eps: tuple[str, ...], test_eps: tuple[str, ...], every: float,
                   sleep_every: float, policies: tuple[str, ...], ray_address: str | None,
                   quiet: bool) -> None:
    """Reproduce Table I and Fig. 4 on simulated episodes: where was each object last seen?

    EPISODES are episode folders written by `robolethe simulate`. Without any, the three
    512 s reference episodes (data/episodes/ep1..ep3, seeds 1-3) are used, rendered first if
    missing. Writes OUT/report.md, OUT/results.json and PNG plots; a rerun reuses rendered
    episodes and the trained encoder.

    With --curves: queries over time instead of one question per object at the end, every
    method against uniform subsampling at the same bytes, parameters chosen on --train
    episodes and reported on --test episodes (the encoder is trained on --train only).
    """
    require(["sim", "encoder"], "robolethe experiment")
    from robolethe.eval.experiment import (
        Config,
        Runner,
        detector_for_episode,
        load_episode,
        run_experiment,
    )
    from robolethe.eval.report import write_report

    if (train_eps or test_eps or policies) and not curves:
        fail(RoboletheError("--train, --test and --policy belong to --curves"))
    if ray_address is not None and curves:
        fail(RoboletheError("--ray runs the Table I experiment's episodes; --curves runs on "
                            "local processes (-j)"))
    try:
        if ray_address is not None:
            from robolethe.fleet.compute import check_address

            check_address(ray_address)  # before hours of rendering or training
        selected = _parse_rows(rows)
        if curves:
            for name in policies:
                from robolethe.policy import Policy

                Policy.load(name)  # a bad policy fails before hours of work
        if curves and (train_eps or test_eps):
            dirs = [Path(e) for e in (*train_eps, *episodes)]
        elif episodes:
            dirs = [Path(e) for e in episodes]
            for d in dirs:
                _check_episode(d)
            names = [d.name for d in dirs]
            if len(set(names)) < len(names):
                raise RoboletheError("two episodes have the same folder name; each one's "
                                     "results are kept under its name")
        elif quick:
            dirs = ensure_episodes(QUICK, QUICK_DURATION_S, progress=not quiet)
        else:
            dirs = ensure_episodes(REFERENCE, 512.0, progress=not quiet)
        out_dir = Path(out)
        start = time.perf_counter()
        encoder_file = Path(encoder_path) if encoder_path else out_dir / "encoder.model"
        if curves:
            report = _curves(dirs, [Path(e) for e in test_eps], out_dir, encoder_file,
                             encoder_steps if encoder_steps is not None else
                             (150 if quick else None), selected, policies, quick, jobs,
                             every, sleep_every, tolerance, quiet, start)
            click.echo(f"\nreport: {report}")
            return
        model, train_info = ensure_encoder(
            dirs, encoder_file,
            encoder_steps if encoder_steps is not None else (150 if quick else None),
            progress=not quiet)
        config = Config(rows=selected, end_to_end=quick if end_to_end is None else end_to_end)
        parallel = (jobs > 1 and len(dirs) > 1) or ray_address is not None
        mode = ("quick" if quick else "full") + (
            f", Ray tasks on {ray_address}" if ray_address is not None
            else f", {jobs} parallel jobs" if parallel else "")

        def extra() -> dict[str, Any]:
            """The report's header: what ran where, and which run its figures come from."""
            return {"machine": describe(),
                    "encoder": model.content_hash, "encoder_train_info": train_info,
                    "experiment_wall_s": round(time.perf_counter() - start, 1),
                    "mode": mode,
                    "figures_from": "end-to-end rerun" if config.end_to_end else
                                    "the staged sweep run (online replay, then sleep stages; "
                                    "times summed, no vacuum)"}

        if parallel:
            results = _run_parallel(dirs, out_dir, encoder_file, jobs, rows, tolerance,
                                    config.end_to_end, quick, ray_address, quiet)
        else:
            eps = [load_episode(d) for d in dirs]
            if quick:
                config.grids = dict(QUICK_GRIDS)
            runner = Runner(out_dir, model, detector_for_episode, tolerance_m=tolerance,
                            progress=not quiet)
            def write_partial(partial: dict[str, Any]) -> None:
                write_report(partial, out_dir, extra())

            results = run_experiment(eps, runner, config, log=click.echo,
                                     on_episode=write_partial)
        report = write_report(results, out_dir, extra())
    except RoboletheError as err:
        fail(err)
    click.echo(f"\nreport: {report}")


def _curves(train: list[Path], test: list[Path], out_dir: Path, encoder_file: Path,
            encoder_steps: int | None, rows: Sequence[int], policies: Sequence[str],
            quick: bool, jobs: int, every: float, sleep_every: float, tolerance: float,
            quiet: bool, start: float) -> Path:
    """``experiment --curves``: see :mod:`robolethe.eval.curves`."""
    from robolethe.eval.curves import COMBO_STEPS, default_settings, run_curves
    from robolethe.eval.curves_report import write_curves_report
    from robolethe.eval.rows import GRIDS

    for d in test:
        _check_episode(d)
    names = [d.name for d in (*train, *test)]
    if len(set(names)) < len(names):
        raise RoboletheError("an episode is given twice (or two share a folder name)")
    model, _ = ensure_encoder(train, encoder_file, encoder_steps,  # training episodes only
                              progress=not quiet)
    try:
        settings = default_settings(rows=rows, policies=policies,
                                    grids=CURVE_QUICK_GRIDS if quick else GRIDS,
                                    steps=(-1, 0, 1) if quick else COMBO_STEPS)
    except ValueError as err:
        raise RoboletheError(str(err)) from err
    results = run_curves([*train, *test], settings, train=[d.name for d in train],
                         test=[d.name for d in test], encoder=encoder_file, jobs=jobs,
                         parts_dir=out_dir / "parts", every_s=every, sleep_every_s=sleep_every,
                         tolerance_m=tolerance, progress=not quiet, log=click.echo)
    return write_curves_report(results, out_dir, {
        "machine": describe(), "encoder": model.content_hash,
        "curves_wall_s": round(time.perf_counter() - start, 1),
        "train": [str(d) for d in train], "test": [str(d) for d in test],
        "every_s": every, "sleep_every_s": sleep_every})


def _run_parallel(dirs: Sequence[Path], out_dir: Path, encoder: Path, jobs: int, rows: str,
                  tolerance: float, end_to_end: bool, quick: bool,
                  ray_address: str | None = None, quiet: bool = True) -> dict[str, Any]:
    """One ``robolethe experiment`` process per episode (at most ``jobs`` at once), or one
    Ray task per episode running the same command line; merged."""
    import subprocess

    parts = out_dir / "parts"

    def argv(d: Path) -> list[str]:
        return ["experiment", str(d), "-o", str(parts / d.name), "--encoder", str(encoder),
                "--rows", rows, "--tolerance", str(tolerance),
                "--end-to-end" if end_to_end else "--staged", "-q",
                *(["--quick"] if quick else [])]

    if ray_address is not None:
        from robolethe.fleet.compute import run_commands

        for d in dirs:
            (parts / d.name).mkdir(parents=True, exist_ok=True)
        codes = run_commands([argv(d) for d in dirs],
                             [str(parts / d.name / "run.log") for d in dirs],
                             address=ray_address, labels=[d.name for d in dirs],
                             progress=not quiet)
        merged = merge_parts(dirs, out_dir)
        failed_eps = [d.name for d, code in zip(dirs, codes, strict=True) if code != 0]
        if failed_eps:
            raise RoboletheError(f"episodes failed: {', '.join(failed_eps)} (see their "
                                 f"run.log); the others are merged in {out_dir}")
        return merged
    pending = list(dirs)
    running: list[tuple[subprocess.Popen[bytes], Path]] = []
    failed = []
    while pending or running:
        while pending and len(running) < jobs:
            d = pending.pop(0)
            part = parts / d.name
            part.mkdir(parents=True, exist_ok=True)
            cmd = [sys.executable, "-m", "robolethe.cli", *argv(d)]
            log = open(part / "run.log", "wb")
            click.echo(f"started {d.name} (log: {part / 'run.log'})")
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT), part))
        time.sleep(2)
        for proc, part in list(running):
            if proc.poll() is not None:
                running.remove((proc, part))
                click.echo(f"finished {part.name} (exit {proc.returncode})")
                if proc.returncode != 0:
                    failed.append(part.name)
    merged = merge_parts(dirs, out_dir)
    if failed:
        raise RoboletheError(f"episodes failed: {', '.join(failed)} (see their run.log); "
                             f"the others are merged in {out_dir}")
    return merged


def merge_parts(dirs: Sequence[Path], out_dir: Path) -> dict[str, Any]:
    """Merge the per-episode results in ``OUT/parts/<episode>/results.json``."""
    parts = out_dir / "parts"
    merged: dict[str, Any] = {}
    for d in dirs:
        path = parts / d.name / "results.json"
        if not path.exists():
            continue
        part_results = json.loads(path.read_text())
        for key, value in part_results.items():
            if isinstance(value, list):
                merged.setdefault(key, []).extend(value)
            elif key not in merged:
                merged[key] = value
    return merged


def _parse_rows(text: str) -> tuple[int, ...]:
    """Table I rows from ``1-5``, ``2,6,16`` or ``1-3,9``.

    Raises:
        RoboletheError: not rows, a row outside 1..16, or a range that ends before it starts.
    """
    problem = f"--rows {text!r}: give Table I rows between 1 and {N_ROWS}, e.g. 1-5 or 2,6,16"
    rows: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        first, dash, last = part.partition("-")
        ends = [first.strip(), last.strip()] if dash else [first]
        if not all(e.isascii() and e.isdigit() and len(e) <= 2 for e in ends):
            raise RoboletheError(problem)
        a, b = int(ends[0]), int(ends[-1])
        if not 1 <= a <= b <= N_ROWS:
            raise RoboletheError(problem)
        rows.update(range(a, b + 1))
    if not rows:
        raise RoboletheError(problem)
    return tuple(sorted(rows))


@click.command("detector-check")
@click.argument("episode", type=click.Path(file_okay=False, exists=True))
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Check every N-th frame.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def detector_check_cmd(episode: str, every: int, as_json: bool) -> None:
    """Validate the pixel detector against the simulator's segmentation.

    Prints precision (detections of objects that are not visible at all count as false) and
    recall by the object's visible size in the image.
    """
    from robolethe.eval.validate import validate_detector

    try:
        _check_episode(Path(episode), ground_truth=True)
        v = validate_detector(Path(episode), every=every).to_json()
    except RoboletheError as err:
        fail(err)
    if as_json:
        click.echo(json.dumps(v, indent=2))
        return
    click.echo(f"{episode}: {v['frames']} frames, {v['detections']} detections, precision "
               f"{100 * (v['precision'] or 0):.2f} % ({v['false_positives']} false)")
    click.echo(f"{'visible pixels':>15} {'visible':>8} {'found':>8} {'recall':>8}")
    for size, row in v["recall_by_size"].items():
        recall = "-" if row["recall"] is None else f"{100 * row['recall']:.1f} %"
        click.echo(f"{size:>15} {row['visible']:>8} {row['hit']:>8} {recall:>8}")
    for key, n in v["top_confusions"].items():
        click.echo(f"  false: {key} ({n}×)")


@click.command("evaluate")
@click.argument("episode", type=click.Path())
@click.option("--policy", "-p", required=True, help="Preset name or policy TOML file.")
@click.option("--encoder", "encoder_path", type=click.Path(dir_okay=False, exists=True),
              help="Trained encoder (from `train-encoder`), for a policy that encodes images "
                   "at its sleeps.")
@click.option("--every", type=FiniteFloat(min=0.1, max=86400.0), default=2.0,
              show_default=True, help="Seconds of episode between query times (0.1 to 86400).")
@click.option("--sleep-every", type=FiniteFloat(min=1.0, max=86400.0), default=60.0,
              show_default=True,
              help="Seconds of episode between sleeps, if the policy has offline steps "
                   "(1 to 86400); it also sleeps at the end.")
@click.option("--tolerance", type=FiniteFloat(min=0, min_open=True), default=0.5,
              show_default=True, help="Metres within which a where-last-seen answer is correct.")
@click.option("--reservoir-draws", type=click.IntRange(1, 50), default=5, show_default=True,
              help="Seeds of reservoir sampling (it is random).")
@click.option("--names", type=click.Choice(["detector", "ground-truth"]), default="detector",
              show_default=True,
              help="For a policy with [rule.sightings]: what names the objects in each replayed "
                   "frame, the evaluation's own detector (the one that answers the queries) or "
                   "the simulator's ground truth (objects showing 10 or more pixels).")
@click.option("-o", "--out", type=OutputPath(file_okay=False, suffix_room=32),
              help="Where report.md, results.json and the plots go "
                   "[default: reports/evaluate/EPISODE-POLICY].")
@click.option("--ray", "ray_address", metavar="ADDRESS",
              help="Run the evaluation as a Ray task (fleet extra): local, auto, HOST:PORT or "
                   "ray://HOST:PORT; the report is written here.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def evaluate_cmd(episode: str, policy: str, encoder_path: str | None, every: float,
                 sleep_every: float, tolerance: float, reservoir_draws: int, names: str,
                 out: str | None, ray_address: str | None, quiet: bool) -> None:
    """Judge one policy on one recorded episode, against uniform and reservoir sampling.

    Records EPISODE (a folder written by `robolethe simulate`) through the policy's online
    filters, sleeps every --sleep-every seconds of data if the policy has offline steps,
    then asks the memory, every --every seconds of episode time, where it last saw each
    object, what it saw at that time and where it was. Uniform subsampling and
    entity-balanced reservoir sampling keep the same stored bytes per entity and are asked
    the same queries. Prints a summary; writes OUT/report.md, OUT/results.json and plots
    (timeline.png: kept and forgotten snapshots with the failed queries; accuracy.png;
    where_errors.png).

    Only simulator episodes carry the object models the detector needs and the raw
    recording the answers are scored against; an LTM recorded elsewhere is refused.

    The detector's answers on every raw frame are cached in EPISODE/cache/ (the one thing
    written into an episode folder; safe to delete, it is computed again).
    """
    require("sim", "robolethe evaluate")
    from robolethe.cli_util import output_name_problem
    from robolethe.eval.evaluate import check_recording, default_out, needs_encoder
    from robolethe.policy import Policy

    start = time.perf_counter()
    try:
        folder = check_recording(episode)
        pol = Policy.load(policy)
        pol.check_extras("robolethe evaluate")
        if needs_encoder(pol) and encoder_path is None:
            raise RoboletheError(f"policy {pol.name} encodes images at its sleeps: give a "
                                 "trained encoder with --encoder MODEL (`robolethe "
                                 "train-encoder` makes one)")
        out_dir = Path(out) if out is not None else default_out(folder, pol.name)
        problem = output_name_problem(out_dir, 32, folder=True)
        if problem:
            raise RoboletheError(problem)
        if out_dir.exists() and not out_dir.is_dir():
            raise RoboletheError(f"{out_dir} exists and is not a folder")

        from robolethe.eval.evaluate import run_evaluation
        from robolethe.eval.evaluate_report import stdout_summary, write_report

        if encoder_path is not None and not needs_encoder(pol):
            click.echo(f"note: {pol.name} encodes nothing; --encoder is not used")
        kwargs: dict[str, Any] = dict(
            encoder=encoder_path if needs_encoder(pol) else None, every_s=every,
            sleep_every_s=sleep_every, tolerance_m=tolerance, reservoir_draws=reservoir_draws,
            names=names, progress=not quiet, log=click.echo)
        if ray_address is not None:
            from functools import partial

            from robolethe.fleet.compute import run_remote

            ev = run_remote(partial(run_evaluation, **{**kwargs, "progress": False}), folder,
                            pol, address=ray_address, desc="evaluate", progress=not quiet)
        else:
            ev = run_evaluation(folder, pol, **kwargs)
        ev.policy_source = policy
        report = write_report(ev, out_dir, time.perf_counter() - start)
    except RoboletheError as err:
        fail(err)
    click.echo("")
    for line in stdout_summary(ev):
        click.echo(line)
    click.echo(f"\nreport: {report} ({time.perf_counter() - start:.1f} s)")


COMMANDS = [experiment_cmd, detector_check_cmd, evaluate_cmd]
