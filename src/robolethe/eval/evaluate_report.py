"""The report of ``robolethe evaluate``: report.md, results.json and three plots.

* ``timeline.png``: per entity, which raw snapshots the policy kept, deleted at a sleep or
  never stored, with the sleeps; per object, its raw sightings by the same colours, and
  every where-last-seen query the policy failed, marked at its query time with a line back
  to the frame the raw memory answered from;
* ``accuracy.png``: where-last-seen accuracy at each query time for the policy and both
  baselines, and the byte share each held at that time;
* ``where_errors.png``: the distribution of where-last-seen errors (answered queries).

Plots use matplotlib's object API (no pyplot, no global state).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from robolethe.eval import queries as Q
from robolethe.eval.evaluate import (
    Evaluation,
    Failure,
    episode_seconds,
    short_entity,
    summary_rows,
    verdict_lines,
)
from robolethe.machine import describe
from robolethe.units import format_size

__all__ = ["FILES", "markdown", "plot_accuracy", "plot_errors", "plot_timeline",
           "stdout_summary", "write_report"]

#: What :func:`write_report` writes into its folder.
FILES: Final[tuple[str, ...]] = ("report.md", "results.json", "timeline.png", "accuracy.png",
                                 "where_errors.png")

#: Query times drawn as lines on the timeline (more would grey it out).
_QUERY_LINES: Final[int] = 80

#: Failed queries listed in report.md (all are in results.json).
_LISTED_FAILURES: Final[int] = 40

_KEPT, _DELETED, _NEVER = "#1f4e9c", "#f0a030", "#d5d5d5"
_COLOURS: Final[dict[str, str]] = {"policy": "#1f4e9c", "uniform": "black",
                                   "reservoir": "#8a8a8a"}


def _pct(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.{digits}f} %"


def _m(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{x:.3f} m"


# --- plots -----------------------------------------------------------------------------------


def _runs(failures: Sequence[Failure], queries: NDArray[np.int64]) -> list[list[Failure]]:
    """Failures of one object with one answer frame at successive query times, grouped."""
    index = {int(t): i for i, t in enumerate(queries.tolist())}
    runs: dict[tuple[str, int, str], list[list[Failure]]] = {}
    for f in sorted(failures, key=lambda f: (f.obj, f.time_ns)):
        key = (f.obj, f.reference_ns, f.outcome)
        groups = runs.setdefault(key, [])
        if groups and index[f.time_ns] == index[groups[-1][-1].time_ns] + 1:
            groups[-1].append(f)
        else:
            groups.append([f])
    return [g for groups in runs.values() for g in groups]


def plot_timeline(ev: Evaluation, path: Path) -> None:
    """Kept / deleted at a sleep / never stored, per entity and per object's sightings, with
    the sleeps and the failed where-last-seen queries."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    raw, life = ev.raw, ev.lifetimes
    entities = list(life.entities)
    seen = np.flatnonzero(ev.detections.found.any(axis=0))
    objects = [ev.detections.objects[k] for k in seen]
    n_e, n_o = len(entities), max(1, len(objects))
    height = 1.3 + 0.42 * n_e + 0.24 * n_o
    fig = Figure(figsize=(13, height))
    axes = fig.subplots(2, 1, sharex=True, gridspec_kw={
        "height_ratios": [0.42 * n_e + 0.3, 0.24 * n_o + 0.3]})
    top, bottom = axes[0], axes[1]
    duration = (raw.end_ns - raw.start_ns) / 1e9

    def ticks(ax: Any, t_s: NDArray[np.float64], y: float, colour: str, half: float,
              n: int) -> None:
        """One line per snapshot; thinner than a pixel where the row holds more snapshots
        than the axis has pixels, so that the colour's density is the kept share's."""
        if t_s.size:
            lw = min(0.9, max(0.3, 1.5 * 0.65 * 1250 / max(1, n)))
            ax.vlines(t_s, y - half, y + half, colors=colour, linewidth=lw, rasterized=True)

    for i, eid in enumerate(entities):
        lt = life.entities[eid]
        t = episode_seconds(raw, lt.times)
        kept, deleted = lt.kept, lt.stored & (lt.died != Q.NEVER)
        y = n_e - 1 - i
        if (~lt.stored).any():  # the background: grey where nothing was stored
            top.broken_barh([(float(t[0]), float(t[-1] - t[0]) or 1e-3)], (y - 0.36, 0.72),
                            color=_NEVER, lw=0)
        ticks(top, t[deleted], y, _DELETED, 0.36, t.size)
        ticks(top, t[kept], y, _KEPT, 0.36, t.size)
        n = lt.times.size
        top.text(1.005, y, f"kept {int(kept.sum())}/{n} ({_pct(kept.sum() / n if n else 0, 1)})",
                 transform=top.get_yaxis_transform(), va="center", fontsize=7)
    top.set_yticks(range(n_e), [short_entity(e) for e in reversed(entities)], fontsize=8)
    top.set_ylim(-0.6, n_e - 0.4)
    top.set_title(f"{ev.policy.name} on {ev.episode}: what the memory kept "
                  f"({_pct(ev.result.share_bytes)} of the bytes) and the where-last-seen "
                  f"queries it failed ({len(ev.failures)} of {ev.result.where.queries})",
                  fontsize=10)

    # Per object: its raw sightings, coloured by the fate of the frame.
    vision = life.entities[raw.vision_id]
    ft = episode_seconds(raw, vision.times)
    deleted_v = vision.stored & (vision.died != Q.NEVER)
    row_of = {name: n_o - 1 - j for j, name in enumerate(objects)}
    for j, k in enumerate(seen):
        hit = ev.detections.found[:, k]
        y = n_o - 1 - j
        ticks(bottom, ft[hit & ~vision.stored], y, _NEVER, 0.3, ft.size)
        ticks(bottom, ft[hit & deleted_v], y, _DELETED, 0.3, ft.size)
        ticks(bottom, ft[hit & vision.kept], y, _KEPT, 0.3, ft.size)
    # The failed queries: a marker at the query time, a line back to the raw answer; a run
    # of failures at successive query times with the same answer frame is one bar.
    queries = ev.result.query_times_ns
    for outcome, marker, colour in (("not found", "x", "#d62728"),
                                    ("incorrect", "v", "#9467bd")):
        fs = [f for f in ev.failures if f.outcome == outcome]
        if not fs:
            continue
        for run in _runs(fs, queries):
            first, last = run[0], run[-1]
            y_run = row_of[first.obj] + 0.34
            t0, t1, ref = episode_seconds(raw, [first.time_ns, last.time_ns,
                                                first.reference_ns])
            bottom.hlines([y_run], [ref], [t0], colors=colour, linewidth=0.7, alpha=0.6)
            bottom.plot([ref], [y_run], ls="", marker="o", ms=3.2, mfc="white", mec=colour,
                        mew=0.8)
            if len(run) > 1:
                bottom.hlines([y_run], [t0], [t1], colors=colour, linewidth=3.2, alpha=0.45)
            bottom.plot([t0, t1] if len(run) > 1 else [t0], [y_run] * min(2, len(run)), ls="",
                        marker=marker, ms=5.0, color=colour, mew=1.2)
        got = [f for f in fs if f.answer_ns is not None]
        if got:
            bottom.plot(episode_seconds(raw, [f.answer_ns or 0 for f in got]),
                        np.array([row_of[f.obj] for f in got], float) + 0.34, ls="",
                        marker="o", ms=2.6, color="black")
    bottom.set_yticks(range(n_o), list(reversed(objects)) or [""], fontsize=7)
    bottom.set_ylim(-0.6, n_o - 0.4 + 0.3)
    bottom.set_xlabel("episode time (s)")
    bottom.set_ylabel("objects (their raw sightings)", fontsize=8)
    for ax in (top, bottom):
        for t_sleep in episode_seconds(raw, life.sleeps_ns):
            ax.axvline(float(t_sleep), color="#2ca02c", ls="--", lw=0.9)
        ax.grid(True, axis="x", alpha=0.25)
        ax.set_xlim(-0.01 * duration, 1.01 * duration)
    show_queries = queries.size <= _QUERY_LINES
    if show_queries:
        for t_q in episode_seconds(raw, queries):
            bottom.axvline(float(t_q), color="black", lw=0.3, alpha=0.25)
    any_deleted = any(bool((lt.stored & (lt.died != Q.NEVER)).any())
                      for lt in life.entities.values())
    outcomes = {f.outcome for f in ev.failures}
    legend = [Line2D([], [], color=_KEPT, lw=2, label="kept"),
              *([Line2D([], [], color=_DELETED, lw=2, label="deleted at a sleep")]
                if any_deleted else []),
              Line2D([], [], color=_NEVER, lw=2, label="never stored (online filters)"),
              *([Line2D([], [], color="#2ca02c", ls="--", lw=1, label="sleep")]
                if life.sleeps_ns else []),
              *([Line2D([], [], color="black", lw=0.6, alpha=0.4, label="query time")]
                if show_queries else []),
              *([Line2D([], [], color="#d62728", marker="x", ls="-", lw=3, alpha=0.6,
                        label="where: not found")]
                if "not found" in outcomes else []),
              *([Line2D([], [], color="#9467bd", marker="v", ls="-", lw=3, alpha=0.6,
                        label="where: too far")]
                if "incorrect" in outcomes else []),
              *([Line2D([], [], color="grey", marker="o", mfc="white", ls="-", lw=0.7,
                        label="← raw memory's answer frame")] if outcomes else []),
              *([Line2D([], [], color="black", marker="o", ms=2.6, ls="",
                        label="policy's answer frame")] if "incorrect" in outcomes else [])]
    fig.legend(handles=legend, loc="lower center", ncol=len(legend), fontsize=7.5, frameon=False,
               bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0, 0.5 / height, 0.93, 1))
    fig.savefig(path, dpi=110)


def plot_accuracy(ev: Evaluation, path: Path) -> None:
    """Where-last-seen accuracy at each query time (policy, uniform, reservoir draws), and
    the byte share each memory held then."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.4))
    acc_ax, share_ax = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    t = episode_seconds(ev.raw, ev.result.query_times_ns)

    def accuracy(r: Q.QueryResult) -> NDArray[np.float64]:
        pq = r.where.per_query.astype(np.float64)
        out: NDArray[np.float64] = np.full(pq.shape[0], np.nan)
        np.divide(pq[:, 1], pq[:, 0], out=out, where=pq[:, 0] > 0)
        return out

    res = np.array([accuracy(r) for r in ev.reservoirs])
    res_share = np.array([r.alive_share_bytes for r in ev.reservoirs])
    n = len(ev.reservoirs)
    if n > 1:
        acc_ax.fill_between(t, np.nanmin(res, axis=0), np.nanmax(res, axis=0),
                            color=_COLOURS["reservoir"], alpha=0.2, lw=0,
                            label=f"reservoir, range of {n} draws")
    label = f"reservoir (mean of {n} draws)" if n > 1 else "reservoir"
    overall = float(np.mean([r.where.accuracy for r in ev.reservoirs]))
    with np.errstate(all="ignore"):
        acc_ax.plot(t, np.nanmean(res, axis=0), ":", marker=".", color=_COLOURS["reservoir"],
                    lw=1.6, label=f"{label}: {_pct(overall, 1)}")
        share_ax.plot(t, 100 * np.nanmean(res_share, axis=0), ":",
                      color=_COLOURS["reservoir"], lw=1.6)
    acc_ax.plot(t, accuracy(ev.uniform), "--", marker=".", color=_COLOURS["uniform"], lw=1.4,
                label=f"uniform: {_pct(ev.uniform.where.accuracy, 1)}")
    acc_ax.plot(t, accuracy(ev.result), "-", marker="o", ms=4, color=_COLOURS["policy"],
                lw=2, label=f"{ev.policy.name}: {_pct(ev.result.where.accuracy, 1)}")
    share_ax.plot(t, 100 * ev.uniform.alive_share_bytes, "--", color=_COLOURS["uniform"])
    share_ax.plot(t, 100 * ev.result.alive_share_bytes, "-", color=_COLOURS["policy"], lw=2)
    if t.size:  # the exact share at the end (the curves use the raw mean size per snapshot)
        share_ax.plot([float(t[-1])], [100 * ev.result.share_bytes], ls="", marker="*", ms=10,
                      color=_COLOURS["policy"], mec="black", mew=0.5,
                      label=f"exact at the end: {_pct(ev.result.share_bytes)}")
        share_ax.legend(fontsize=7, loc="upper right")
    asked = ev.result.where.per_query[:, 0]
    with np.errstate(all="ignore"):
        lowest = np.nanmin(np.concatenate([accuracy(ev.result), accuracy(ev.uniform),
                                           res.ravel(), [1.0]]))
    bottom = max(0.0, math.floor((float(lowest) - 0.05) * 10) / 10)
    span = 1.0 - bottom
    stride = max(1, math.ceil(t.size / 30))
    for i in range(0, t.size, stride):
        acc_ax.text(float(t[i]), 1.0 + 0.06 * span, str(int(asked[i])), ha="center",
                    va="center", fontsize=7, color="grey")
    acc_ax.set_ylim(bottom - 0.02 * span, 1.0 + 0.1 * span)
    step = 0.1 if 1 - bottom > 0.35 else 0.05 if 1 - bottom > 0.12 else 0.02
    marks = np.arange(1.0, bottom - 1e-9, -step)[::-1]
    acc_ax.set_yticks(marks, [f"{100 * m:.0f} %" for m in marks])
    acc_ax.set_ylabel("where-last-seen accuracy")
    acc_ax.set_title(f"{ev.policy.name} on {ev.episode} against uniform and reservoir "
                     f"sampling at the same bytes per entity (grey: objects asked at each time)",
                     fontsize=10)
    acc_ax.legend(fontsize=8, loc="best")
    share_ax.set_ylabel("bytes held (% of raw\nso far, at raw mean\nsize per snapshot)",
                        fontsize=7)
    share_ax.set_xlabel("query time (s of episode)")
    for ax in (acc_ax, share_ax):
        ax.grid(True, alpha=0.25)
        for t_sleep in episode_seconds(ev.raw, ev.lifetimes.sleeps_ns):
            ax.axvline(float(t_sleep), color="#2ca02c", ls="--", lw=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def plot_errors(ev: Evaluation, path: Path) -> None:
    """Share of where-last-seen queries answered within each distance (all asked queries in
    the denominator, so a curve tops out at the share answered at all)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4.6))
    ax = fig.subplots()
    tol = ev.result.tolerance_m
    lowest = 1.0
    for name, r, style in (("reservoir (seed 0)", ev.reservoirs[0], ":"),
                           ("uniform", ev.uniform, "--"), (ev.policy.name, ev.result, "-")):
        e = np.sort(r.where.errors_m)
        n = r.where.queries
        if not n:
            continue
        colour = _COLOURS["policy" if r is ev.result else
                          "uniform" if r is ev.uniform else "reservoir"]
        lowest = min(lowest, float((e <= 0).sum()) / n)
        x = np.concatenate([[0.0], e, [max(10.0, float(e[-1]) if e.size else 0.0)]])
        y = np.concatenate([[0.0], np.arange(1, e.size + 1) / n, [e.size / n]])
        ax.step(x, y, where="post", ls=style, color=colour, lw=2 if r is ev.result else 1.4,
                label=f"{name}: {_pct(r.where.accuracy, 1)} within {tol:g} m, "
                      f"{r.where.not_found} not found")
    ax.axvline(tol, color="#d62728", lw=0.8, ls="-.", label=f"tolerance {tol:g} m")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_xlim(0, None)
    bottom = max(0.0, math.floor((lowest - 0.05) * 10) / 10)
    ax.set_ylim(bottom, 1.0 + 0.03 * (1.0 - bottom))
    ax.set_xlabel("error of the answer against the raw memory's (m; linear below 0.1 m)")
    ax.set_ylabel("share of where-last-seen queries\nanswered within the distance")
    ax.set_title(f"where-last-seen errors on {ev.episode} ({ev.result.where.queries} queries)",
                 fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="lower right", framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# --- text ------------------------------------------------------------------------------------


def stdout_summary(ev: Evaluation) -> list[str]:
    """The summary table and the verdicts, as lines."""
    rows = summary_rows(ev)
    n = len(ev.reservoirs)
    head = ("", ev.policy.name, "uniform", f"reservoir ({n})" if n > 1 else "reservoir")
    width = max(len(r[0]) for r in rows)
    cols = [max(len(head[c]), *(len(r[c]) for r in rows)) for c in range(1, 4)]

    def line(r: Sequence[str]) -> str:
        return f"{r[0]:<{width}}  " + "  ".join(f"{v:>{w}}" for v, w in
                                                zip(r[1:], cols, strict=True))

    out = [line(head), line(["-" * width, *("-" * w for w in cols)])]
    out += [line(r) for r in rows]
    out.append("")
    out.append(f"On this recording, {ev.policy.name} against the baselines at its bytes:")
    out += [f"  {v}" for v in verdict_lines(ev)]
    return out


def _fmt_measure(key: str, x: float | None) -> str:
    if x is None:
        return "–"
    if key.endswith("_m"):
        return _m(x)
    if key == "pose_missing":
        return f"{x:.0f}"
    return _pct(x)


def _where_distribution(name: str, r: Q.QueryResult) -> str:
    w = r.where
    e = w.errors_m
    tol = r.tolerance_m
    bins = [(0.0, tol), (tol, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, math.inf)]
    counts = []
    for k, (lo, hi) in enumerate(bins):
        sel = (e <= hi) & (e > lo) if k else e <= hi
        if hi <= lo:
            counts.append("–")
            continue
        counts.append(str(int(sel.sum())))

    def q(p: float) -> str:
        return _m(float(np.percentile(e, p))) if e.size else "–"

    return (f"| {name} | {w.queries} | {e.size} | {q(50)} | {q(90)} | {q(95)} | "
            f"{_m(float(e.max())) if e.size else '–'} | " + " | ".join(counts) +
            f" | {w.not_found} |")


def markdown(ev: Evaluation, data: dict[str, Any], wall_s: float | None = None) -> str:
    """report.md for ``ev`` (``data``: its :meth:`~Evaluation.to_json`)."""
    r, u, rs = ev.result, ev.uniform, ev.reservoirs
    n = len(rs)
    ep = data["episode"]
    pol = ev.policy
    lines = [f"# `{pol.name}` on `{ev.episode}`: queries over time against uniform and "
             "reservoir sampling at the same bytes", ""]
    where = {m["key"]: m for m in data["comparison"]}["where"]
    lines += [f"**{pol.name}** kept **{_pct(r.share_bytes)}** of the stored bytes "
              f"({_pct(r.share_snapshots)} of the snapshots) and answered "
              f"**{_pct(r.where.accuracy)}** of {r.where.queries} where-last-seen queries "
              f"correctly; uniform subsampling at the same bytes answered "
              f"{_pct(u.where.accuracy)}, reservoir sampling {_pct(where['reservoir_mean'])} "
              f"(mean of {n} draw{'s' if n > 1 else ''}, {_pct(where['reservoir_min'])} – "
              f"{_pct(where['reservoir_max'])}). On this recording:", ""]
    lines += [f"- {v}" for v in verdict_lines(ev)]
    pu = data["paired_where"]["uniform"]
    lines += ["", f"Query by query (the same {r.where.queries} (time, object) pairs are asked "
              f"of every method): {pu['policy_only']} answered correctly by {pol.name} only, "
              f"{pu['baseline_only']} by uniform only, {pu['both']} by both, {pu['neither']} "
              "by neither. The queries at successive times about one object share its "
              "sightings, so they are not independent: a difference of a few queries is "
              "one sighting kept or lost, on one recording.", ""]

    sleeps = data["sleeps_s"]
    from robolethe.policies import preset_names

    source = (("a preset" if pol.name in preset_names() else "built in code")
              if ev.policy_source == pol.name else f"from `{ev.policy_source}`")
    settings = data["settings"]
    lines += ["## What was run", "",
              f"- **Episode** `{ep['dir']}`: seed {ep.get('seed', '?')}, profile "
              f"{ep.get('profile', '?')}, {ep['duration_s']:.1f} s, {ep['objects']} objects "
              f"({ep['objects_seen']} seen by the detector), {ep['raw_snapshots']} raw "
              f"snapshots, {format_size(ep['raw_bytes'])} stored.",
              f"- **Policy** `{pol.name}` ({source}): {pol.description or '–'}",
              *[f"  - {d}" for d in data["policy"]["describe"]],
              f"- **Recording**: the raw episode was replayed in time order through the policy's "
              f"online filters into a fresh memory (working memory {settings['capacity']} "
              "snapshots per entity; the queries read the long-term memory only, not the "
              "newest snapshots still waiting in working memory)"
              + (f", slept every {settings['sleep_every_s']:g} s of episode time and at its end "
                 f"({len(sleeps)} sleeps, at {', '.join(f'{s:g}' for s in sleeps)} s)"
                 if pol.has_offline else "; the policy has no offline steps, so it never slept")
              + (f"; encoder {ev.encoder_hash[:12]}" if ev.encoder_hash else "") + ".",
              f"- **Time in the policy**: online filters {ev.lifetimes.online_s:.2f} s, "
              f"offline passes {ev.lifetimes.offline_s:.2f} s (wall)."
              + (" The policy keeps everything, so nothing was replayed." if not pol.has_online
                 and not pol.has_offline else ""),
              f"- **Queries** every {settings['every_s']:g} s of episode time and at its end "
              f"({r.query_times_ns.size} query times), answered from what the memory held at "
              "each time: where-last-seen for every object the raw memory had seen by then "
              f"(correct within {r.tolerance_m:g} m of the raw memory's answer), scene-at-t "
              "(the objects the detector finds in the newest frame held, against the raw "
              "frame at t) and pose-at-t (the newest pose held against the raw one).",
              f"- **Baselines** at the policy's stored-byte share, entity by entity "
              f"(its kept stored bytes over the raw LTM's): uniform subsampling (evenly "
              f"spaced snapshots) and entity-balanced reservoir sampling ({n} draws, seeds "
              f"0–{n - 1}). Their bytes are the kept snapshots times the raw mean bytes per "
              "snapshot (the store does not give per-snapshot sizes), so they match the "
              "policy's within one snapshot per entity. `experiment --curves` compares at "
              "the same *total* share instead.",
              "- **Parameters**: robolethe does not know how this policy's parameters were "
              "chosen. If they were tuned on this episode, these numbers flatter it; judge a "
              "policy on recordings not used to tune it.",
              f"- **Machine**: {describe()}; wall seconds: "
              + ", ".join(f"{k.removesuffix('_s')} {v:.1f}"
                          + (" (cached)" if k == "detect_s"
                             and settings.get("detections_cache_found") else "")
                          for k, v in data["timings_s"].items()
                          if k not in ("total_s", "command_until_report_s"))
              + f" (total {data['timings_s']['total_s']:.1f} s"
              + (f"; the command until this report {wall_s:.1f} s" if wall_s is not None
                 else "") + ").", ""]

    lines += ["## What was kept", "",
              "| entity | raw | kept | never stored | deleted at a sleep | kept bytes | "
              "uniform kept | uniform bytes | reservoir kept | reservoir bytes |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    tot = {k: 0 for k in ("raw", "kept", "never", "deleted", "kb", "rb", "uk", "ub", "rk",
                          "rsb")}
    for eid, e in data["entities"].items():
        nr = e["raw_snapshots"]
        lines.append(
            f"| `{short_entity(eid)}` | {nr} | {e['kept_snapshots']} "
            f"({_pct(e['kept_snapshots'] / nr if nr else math.nan, 1)}) | {e['never_stored']} | "
            f"{e['deleted_at_a_sleep']} | {format_size(e['kept_bytes'])} "
            f"({_pct(e['kept_bytes'] / e['raw_bytes'] if e['raw_bytes'] else math.nan)}) | "
            f"{e['uniform_kept_snapshots']} | {format_size(e['uniform_kept_bytes'])} | "
            f"{e['reservoir_kept_snapshots']} | {format_size(e['reservoir_kept_bytes'])} |")
        for k, v in (("raw", nr), ("kept", e["kept_snapshots"]), ("never", e["never_stored"]),
                     ("deleted", e["deleted_at_a_sleep"]), ("kb", e["kept_bytes"]),
                     ("rb", e["raw_bytes"]), ("uk", e["uniform_kept_snapshots"]),
                     ("ub", e["uniform_kept_bytes"]), ("rk", e["reservoir_kept_snapshots"]),
                     ("rsb", e["reservoir_kept_bytes"])):
            tot[k] += v
    lines += [f"| **total** | {tot['raw']} | {tot['kept']} ({_pct(r.share_snapshots, 1)}) | "
              f"{tot['never']} | {tot['deleted']} | {format_size(tot['kb'])} "
              f"({_pct(r.share_bytes)}) | {tot['uk']} | {format_size(tot['ub'])} "
              f"({_pct(u.share_bytes)}) | {tot['rk']} | {format_size(tot['rsb'])} "
              f"({_pct(rs[0].share_bytes)}) |", "",
              f"Policy bytes are read from its memory"
              f"{'' if r.bytes_exact else ' (estimated)'}; reservoir columns are seed 0. "
              "Averaged over the query times, the memory held "
              f"{_pct(r.mean_alive_share_bytes)} of the bytes recorded so far (uniform "
              f"{_pct(u.mean_alive_share_bytes)}, reservoir "
              f"{_pct(float(np.mean([x.mean_alive_share_bytes for x in rs])))}): a reservoir "
              "is full from early on, while uniform and online filters grow with the episode.",
              ""]

    lines += ["## Queries", "",
              f"| measure | {pol.name} | uniform | reservoir (mean, min – max) | "
              "vs uniform | vs reservoir mean | draws beaten |",
              "|---|---:|---:|---:|---|---|---:|"]
    for m in data["comparison"]:
        k = m["key"]
        lines.append(f"| {m['label']} | {_fmt_measure(k, m['policy'])} | "
                     f"{_fmt_measure(k, m['uniform'])} | {_fmt_measure(k, m['reservoir_mean'])} "
                     f"({_fmt_measure(k, m['reservoir_min'])} – "
                     f"{_fmt_measure(k, m['reservoir_max'])}) | {m['vs_uniform']} | "
                     f"{m['vs_reservoir_mean']} | {m['reservoir_draws_beaten']}/{n} |")
    lines += ["", "Where-last-seen in Fig. 4's classes, and scene-at-t counts:", "",
              "| method | asked | correct | incorrect | not found | scene true pos. | "
              "scene found | scene raw | no frame held | pose missing |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, x in ((pol.name, r), ("uniform", u), ("reservoir (seed 0)", rs[0])):
        lines.append(f"| {name} | {x.where.queries} | {x.where.correct} | {x.where.incorrect} | "
                     f"{x.where.not_found} | {x.scene.true_positive} | "
                     f"{x.scene.method_objects} | {x.scene.raw_objects} | {x.scene.no_frame} | "
                     f"{x.pose.missing} |")
    tol = r.tolerance_m
    lines += ["", "### Where-last-seen error distribution", "",
              "Distance of each answer from the raw memory's (answered queries only):", "",
              f"| method | asked | answered | median | p90 | p95 | max | ≤ {tol:g} m | "
              f"{tol:g}–1 m | 1–2 m | 2–5 m | > 5 m | not found |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
              _where_distribution(pol.name, r), _where_distribution("uniform", u),
              _where_distribution("reservoir (seed 0)", rs[0]), "",
              "### By age of the sighting", "",
              "Age: query time minus the time of the raw memory's last sighting. Recent "
              "sightings are easy (the robot may still see the object); forgetting shows on "
              "old ones.", "",
              f"| age | asked | {pol.name} | uniform | reservoir (mean) |",
              "|---|---:|---:|---:|---:|"]
    res_ages = [x.where.by_age() for x in rs]
    for i, b in enumerate(r.where.by_age()):
        lo, hi = b["age_s"]
        span = f"{lo:g}–{hi:g} s" if hi is not None else f"≥ {lo:g} s"
        ub = u.where.by_age()[i]
        racc = [a[i]["accuracy"] for a in res_ages if a[i]["accuracy"] is not None]
        lines.append(f"| {span} | {b['queries']} | {_pct(b['accuracy'], 1)} "
                     f"({b['correct']}) | {_pct(ub['accuracy'], 1)} ({ub['correct']}) | "
                     f"{_pct(float(np.mean(racc)) if racc else None, 1)} |")
    fails = data["failures"]
    lines += ["", f"### Where-last-seen queries {pol.name} failed ({len(fails)})", ""]
    if fails:
        causes = {c: sum(f["cause"] == c for f in fails)
                  for c in ("not found", "older frame", "pose")}
        lines += [f"{causes['not found']} not found (no frame held then shows the object), "
                  f"{causes['older frame']} answered from an older sighting than the raw "
                  f"memory's, {causes['pose']} from the same frame but placed by a pose the "
                  "memory no longer held near it (the pose memory's error).", "",
                  "Query time, object, outcome, the frame the raw memory answered from, the "
                  "frame the policy answered from"
                  + (f"; the first {_LISTED_FAILURES} of {len(fails)}, all in results.json"
                     if len(fails) > _LISTED_FAILURES else "") + ":", "",
                  "| query (s) | object | outcome | raw answer frame (s) | age (s) | "
                  "policy's frame (s) | cause | error |",
                  "|---:|---|---|---:|---:|---:|---|---:|"]
        for f in fails[:_LISTED_FAILURES]:
            age = f["query_s"] - f["raw_answer_frame_s"]
            mine = "–" if f["answer_frame_s"] is None else f"{f['answer_frame_s']:.2f}"
            lines.append(f"| {f['query_s']:.1f} | {f['object']} | {f['outcome']} | "
                         f"{f['raw_answer_frame_s']:.2f} | {age:.1f} | {mine} | {f['cause']} | "
                         f"{_m(f['error_m'])} |")
    else:
        lines.append("None: every where-last-seen query was answered correctly.")
    lines += ["", "## Plots", "",
              "**Timeline** — per entity, every raw snapshot the policy kept (blue), deleted "
              "at a sleep (orange) or never stored (grey), with the sleeps (green); per "
              "object, its raw sightings in the same colours, and each where-last-seen query "
              "the policy failed: a red × (not found) or purple ▽ (too far) at the query "
              "time (a bar from the first to the last of a run of successive query times), "
              "a line back to the frame the raw memory answered from (○), and the frame the policy "
              "answered from (●, on the ○ when only the pose was wrong).", "",
              "![timeline](timeline.png)", "",
              "**Accuracy over time** — where-last-seen accuracy at each query time, and the "
              "byte share each memory held then.", "",
              "![accuracy](accuracy.png)", "",
              "**Error distribution** — where-last-seen answers within each distance.", "",
              "![where errors](where_errors.png)", "",
              "All numbers: `results.json`."]
    return "\n".join(lines) + "\n"


def _jsonable(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


def write_report(ev: Evaluation, out: str | Path, wall_s: float | None = None) -> Path:
    """Write :data:`FILES` into ``out`` (created); returns report.md's path."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    data = _jsonable(ev.to_json())
    if wall_s is not None:
        data["timings_s"]["command_until_report_s"] = round(wall_s, 3)
    data["machine"] = describe()
    plot_timeline(ev, folder / "timeline.png")
    plot_accuracy(ev, folder / "accuracy.png")
    plot_errors(ev, folder / "where_errors.png")
    (folder / "results.json").write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
    report = folder / "report.md"
    report.write_text(markdown(ev, data, wall_s))
    return report
