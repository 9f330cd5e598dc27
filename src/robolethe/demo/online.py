"""``robolethe demo --synthetic``: online forgetting on a generated camera and joint stream.

Seconds, no simulator: the stream of :mod:`robolethe.testing.synthetic` goes through a
policy's online filters into an LTM, and the ledger explains what was forgotten and why.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING

import click
from tqdm import tqdm

from robolethe.memory import Memory
from robolethe.policy import Policy
from robolethe.recall import open_ltm
from robolethe.store import remove_ltm
from robolethe.testing.synthetic import IMAGE_ID, StreamConfig, generate, stream_times

if TYPE_CHECKING:
    from robolethe.store import LedgerRow

__all__ = ["run_online_demo"]


def run_online_demo(out: Path, policy_name: str = "table1-6", duration_s: float = 30.0) -> Path:
    """Stream a generated episode through ``policy_name`` into ``out/demo.ltm`` and report.

    Returns:
        The path of the plot of every camera decision.

    Raises:
        PolicyError: ``policy_name`` is neither a preset nor a policy file.
    """
    policy = Policy.load(policy_name)
    out.mkdir(parents=True, exist_ok=True)
    ltm = out / "demo.ltm"
    remove_ltm(ltm)
    cfg = StreamConfig(duration_s=duration_s)
    n_total = sum(len(times) for times in stream_times(cfg))
    click.echo(f"policy {policy.name}: {policy.description}")
    for line in policy.describe().splitlines():
        click.echo(f"  {line}")
    start = time.perf_counter()
    with Memory(ltm, policy=policy, capacity=30) as mem:
        for eid, t, fields in tqdm(generate(cfg), total=n_total, desc="streaming", unit="snap",
                                   leave=False):
            mem.commit(eid, t, fields)
        filter_s = mem.filter_seconds
    wall = time.perf_counter() - start

    with open_ltm(ltm) as store:
        infos = [store.info(e) for e in store.entities()]
        ledger = list(store.ledger())
        size = store.file_size()
    click.echo(f"\n{duration_s:g} s of {cfg.camera_hz:g} Hz {cfg.width}x{cfg.height} RGB and "
               f"{cfg.joints_hz:g} Hz joints streamed in {wall:.2f} s; online filters took "
               f"{filter_s * 1e3:.1f} ms ({100 * filter_s / duration_s:.3f} % of the stream's "
               "duration)")
    click.echo(f"\n{'entity':<42} {'offered':>8} {'kept':>6} {'kept %':>7} {'raw MB':>7} "
               f"{'stored MB':>9}")
    for i in infos:
        click.echo(f"{str(i.id):<42} {i.offered:>8} {i.stored:>6} "
                   f"{100 * (i.kept_fraction or 0):>6.2f}% {i.offered_nbytes / 1e6:>7.2f} "
                   f"{i.stored_nbytes / 1e6:>9.3f}")
    click.echo(f"LTM file: {size / 1e6:.2f} MB ({ltm})")

    click.echo("\nwhy snapshots were forgotten (deciding mechanism):")
    forgotten = Counter((str(r.entity), r.mechanism) for r in ledger if not r.kept)
    for (eid, mech), n in sorted(forgotten.items()):
        click.echo(f"  {eid:<42} {mech:<12} {n:>6}")
    click.echo("\na few decisions on camera frames (from the ledger):")
    image_rows = [r for r in ledger if str(r.entity) == IMAGE_ID]
    for r in image_rows[:: max(1, len(image_rows) // 8)][:8]:
        score = "first snapshot" if r.score is None else f"score {r.score:9.3f}"
        threshold = "-" if r.threshold is None else f"{r.threshold:g}"
        click.echo(f"  t={r.time_ns / 1e9:7.3f} s  {r.mechanism:<10} {score}  vs "
                   f"{threshold} -> {'kept' if r.kept else 'forgotten'}")

    plot = out / "online_forgetting.png"
    _plot(image_rows, plot)
    click.echo(f"\nplot of every camera decision: {plot}")
    click.echo(f"ask the LTM yourself:  robolethe info {ltm}   robolethe ledger {ltm} --forgotten")
    return plot


def _plot(rows: list[LedgerRow], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 5))
    axes = fig.subplots(2, 1, sharex=True)
    by_mech: dict[str, list[LedgerRow]] = {}
    for r in rows:
        if r.score is not None:
            by_mech.setdefault(r.mechanism, []).append(r)
    for ax, mech in zip(axes, ("frequency", "similarity"), strict=True):
        rs = by_mech.get(mech, [])
        if not rs:
            ax.set_visible(False)
            continue
        for kept, colour, label in ((True, "tab:green", "passed"), (False, "tab:red", "forgot")):
            sel = [r for r in rs if r.kept == kept]
            # Log axes: an identical frame scores 0, drawn at the bottom of the axis.
            ax.scatter([r.time_ns / 1e9 for r in sel], [max(r.score or 0.0, 1e-2) for r in sel],
                       s=6, c=colour, label=label)
        if rs[0].threshold is not None:
            ax.axhline(rs[0].threshold, color="k", lw=0.8, ls="--", label="threshold")
        ax.set_ylabel("elapsed ms" if mech == "frequency" else "mean dissimilarity")
        ax.set_title(f"{mech} filter on camera frames")
        ax.legend(loc="upper right", fontsize=8)
        if mech == "similarity":
            ax.set_yscale("log")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
