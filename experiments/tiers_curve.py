"""The accuracy–bytes curve of ``budget fill=4`` with and without storage tiers (issue 14).

For each episode and byte cap (a share of the episode's raw bytes, one cap per entity split as
the recording splits its bytes, :func:`robolethe.eval.curves.fill_policy`), the policy of the
judged run's ``budget fill=4`` family (online: each entity keeps 4 × the cap's share of its
snapshots by novelty; a sleep every 2 s evicts by value down to the caps) is evaluated as
``robolethe evaluate EPISODE -p POLICY --every 10 --sleep-every 2`` does
(:func:`robolethe.eval.evaluate.run_evaluation`): once as it is and once per tiers variant,
the same policy with a ``[rule.offline.tiers]`` table in the camera's rule (raw frames lossless
WebP after a sleep, lossy after ``lossy_after``; the budget keeps a frame lossy before it
forgets it). Uniform subsampling and reservoir sampling are asked the same queries at the
bytes each run kept, entity by entity (as ``evaluate`` reports them; their snapshots at the
raw mean bytes, i.e. without tiers). Each run's end-of-episode failures are put in the
categories of :mod:`robolethe.eval.end_failures`, plus one of our own: ``lossy-missed`` (a
failure whose sighting had a kept frame in which the detector finds the object on the raw
frame but not on the lossy one the memory holds).

Tiers variants are written ``CODEC:QUALITY:LOSSY_AFTER_S`` (``webp:75:10``; ``LOSSY_AFTER_S``
``never``: frames turn lossy only when the budget would otherwise forget them).

Run (one at a time on a shared machine; a 512 s episode takes 30-120 s per run)::

    nice -n 19 .venv/bin/python experiments/tiers_curve.py data/episodes/ep1 \\
        --tiers webp:90:never --tiers webp:90:10 -o reports/tiers_curve

Each run is saved as ``OUT/runs/EPISODE--VARIANT--CAP.json`` and reused by a later call (so a
session can add episodes, caps or variants; ``--force`` reruns). Every call then writes
``OUT/tiers_curve.md`` (tables over every saved run), ``OUT/tiers_curve.json`` and one plot
per episode, ``OUT/tiers_curve-EPISODE.png`` (where-last-seen and end-of-episode answers
against kept bytes).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.episode import load_ground_truth  # noqa: E402
from robolethe.eval import curves as C  # noqa: E402
from robolethe.eval import queries as Q  # noqa: E402
from robolethe.eval.end_failures import CATEGORIES, diagnose  # noqa: E402
from robolethe.eval.evaluate import Evaluation, run_evaluation  # noqa: E402
from robolethe.policy import Policy  # noqa: E402

#: Caps of the curve: 0.25, 0.5, 1, 2, 5 % of the raw bytes.
DEFAULT_CAPS = (0.0025, 0.005, 0.01, 0.02, 0.05)
NO_TIERS = "none"
#: Points without tiers copied from an ``experiment --curves`` run (``--judged``).
JUDGED = "none (judged run)"
VISION = "Vision/ImageRGB/head_camera/rgb"
LOSSY_MISSED = "lossy-missed"


def parse_variant(text: str) -> tuple[str, int, float | None]:
    """``CODEC:QUALITY:LOSSY_AFTER_S`` → (codec, quality, seconds or None for never)."""
    parts = text.split(":")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: write CODEC:QUALITY:LOSSY_AFTER_S "
                                         "(webp:75:10)")
    codec, quality, after = parts
    if codec not in ("webp", "jpeg"):
        raise argparse.ArgumentTypeError(f"{text!r}: the codec is webp or jpeg")
    try:
        q = int(quality)
        seconds = None if after == "never" else float(after)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: {err}") from err
    if not 1 <= q <= 100 or (seconds is not None and not (seconds >= 0
                                                          and math.isfinite(seconds))):
        raise argparse.ArgumentTypeError(f"{text!r}: quality 1-100, lossy_after >= 0 s")
    return codec, q, seconds


def tiers_table(codec: str, quality: int, lossy_after_s: float | None) -> str:
    lines = ["[rule.offline.tiers]"]
    if lossy_after_s is not None:
        lines.append(f'lossy_after = "{lossy_after_s:g} s"')
    lines += [f'codec = "{codec}"', f"quality = {quality}", 'raw_codec = "webp-lossless"']
    return "\n".join(lines) + "\n"


def split_caps(raw: Q.RawEpisode, share: float, pose_share: float | None) -> dict[str, int]:
    """:func:`~robolethe.eval.curves.share_caps`, or with ``pose_share``: the global pose's
    cap ``pose_share`` of its raw bytes and the camera's cap smaller by the difference (the
    whole memory's cap unchanged)."""
    caps = C.share_caps(raw, share)
    if pose_share is None:
        return caps
    pose = max(1, round(pose_share * raw.nbytes[raw.pose_id]))
    caps[raw.vision_id] -= pose - caps[raw.pose_id]
    caps[raw.pose_id] = pose
    if caps[raw.vision_id] < 1:
        raise SystemExit(f"error: a pose cap of {100 * pose_share:g} % leaves the camera "
                         "nothing")
    return caps


def cap_policy(raw: Q.RawEpisode, share: float, fill: float, variant: str,
               pose_share: float | None = None) -> Policy:
    """``budget fill=C`` at ``share`` (as the judged curves run it), with the variant's tiers
    step in every camera rule (``variant`` ``none``: as it is); ``pose_share``: see
    :func:`split_caps`."""
    name = f"budget-fill{fill:g}-{100 * share:g}pct" + ("" if variant == NO_TIERS
                                                         else f"-tiers-{variant}")
    if pose_share is not None:
        name += f"-pose{100 * pose_share:g}pct"
    base = C.fill_policy(split_caps(raw, share, pose_share), min(1.0, fill * share),
                         C.fill_rates(raw), name=name.replace(":", "-"))
    if variant == NO_TIERS:
        return base
    table = tiers_table(*parse_variant(variant))
    head, *rules = base.text.split("\n[[rule]]\n")
    if not any(r.lstrip().startswith('match = "Vision') for r in rules):
        raise SystemExit(f"error: {raw.path}: no camera rule to give a tiers step")
    rules = [r.rstrip("\n") + "\n" + table if r.lstrip().startswith('match = "Vision') else r
             for r in rules]
    return Policy.from_toml("\n[[rule]]\n".join([head, *rules]), origin=name)


def _lossy_missed(ev: Evaluation, failure: Any) -> bool:
    """Whether a kept frame of the failure's sighting shows the object on the raw frame but
    not on the lossy version the memory held at the end."""
    life, raw = ev.lifetimes, ev.raw
    if failure.run_s is None or life.rebuilt is None:
        return False
    frames = raw.times[raw.vision_id]
    start = raw.start_ns
    a = int(np.searchsorted(frames, start + round(failure.run_s[0] * 1e9) - 1))
    b = int(np.searchsorted(frames, start + round(failure.run_s[1] * 1e9) + 1))
    k = ev.detections.objects.index(failure.obj)
    kept = life.entities[raw.vision_id].kept[a:b]
    lossy = life.rebuilt.since[a:b] != Q.NEVER
    col = life.rebuilt.objects.index(failure.obj)
    return bool(np.any(kept & lossy & ev.detections.found[a:b, k]
                       & ~life.rebuilt.found[a:b, col]))


def run_point(folder: Path, share: float, fill: float, variant: str, every_s: float,
              sleep_every_s: float, draws: int, quiet: bool,
              pose_share: float | None = None) -> dict[str, Any]:
    raw = Q.load_raw(folder)
    pol = cap_policy(raw, share, fill, variant, pose_share)
    t0 = time.perf_counter()
    ev = run_evaluation(folder, pol, every_s=every_s, sleep_every_s=sleep_every_s,
                        reservoir_draws=draws, progress=not quiet)
    wall = time.perf_counter() - t0
    gt = load_ground_truth(folder)
    names = [str(n) for n in gt["object_names"]]
    diag = diagnose(ev.lifetimes, ev.raw, ev.detections, gt["visible_pixels"], names,
                    episode=folder.name)
    categories: Counter[str] = Counter()
    failures = []
    for f in diag.failures:
        cat = LOSSY_MISSED if _lossy_missed(ev, f) else f.category
        categories[cat] += 1
        failures.append({"object": f.obj, "category": cat, "diagnosed": f.category,
                         "reference_s": f.reference_s, "answer_s": f.answer_s,
                         "run_s": f.run_s, "stored": f.stored, "kept": f.kept,
                         "evicted_showing": f.evicted_showing})
    m = {x.key: x.to_json() for x in ev.measures()}
    life = ev.lifetimes
    vision = life.entities[raw.vision_id]
    lossy = 0 if life.rebuilt is None else int((vision.kept
                                                & (life.rebuilt.since != Q.NEVER)).sum())
    return {
        "episode": folder.name, "dir": str(folder),
        "variant": variant + ("" if pose_share is None else f" pose {100 * pose_share:g} %"),
        "cap": share, "pose_share": pose_share,
        "fill": fill, "every_s": every_s, "sleep_every_s": sleep_every_s,
        "policy": pol.text,
        "kept_share_bytes": ev.result.share_bytes,
        "kept_share_snapshots": ev.result.share_snapshots,
        "frames_kept": int(vision.kept.sum()), "frames_raw": int(vision.times.size),
        "frames_lossy": lossy,
        "vision_bytes": ev.result.kept_bytes.get(raw.vision_id, 0),
        "uniform_frames": ev.uniform.kept_snapshots.get(raw.vision_id, 0),
        "where": m["where"]["policy"], "where_uniform": m["where"]["uniform"],
        "where_reservoir": m["where"]["reservoir_mean"],
        "end": m["where_end"]["policy"], "end_uniform": m["where_end"]["uniform"],
        "end_reservoir": m["where_end"]["reservoir_mean"],
        "end_asked": diag.asked, "end_correct": diag.correct,
        "end_categories": dict(categories), "end_failures": failures,
        "timings_s": {**ev.timings, "wall_s": wall, "diagnose_s": time.perf_counter() - t0
                      - wall},
    }


def judged_points(path: Path, episodes: Sequence[str], caps: Sequence[float],
                  fill: float) -> list[dict[str, Any]]:
    """``budget fill=C`` points of an ``experiment --curves`` run (its ``results.json``) in
    this script's form: uniform at the same bytes as that run measured it, reservoir
    interpolated on that run's reservoir curve (log bytes), no failure categories."""
    doc = json.loads(path.read_text())
    family = f"budget fill={fill:g}"
    raw_frames = {e["name"]: e["raw_snapshots"][VISION] for e in doc["episodes"]}
    out = []
    for ep in episodes:
        res = sorted((q["share_bytes"], q["metrics"]["where"], q["metrics"]["end"])
                     for q in doc["points"] if q["episode"] == ep and q["family"] == "reservoir")
        for q in doc["points"]:
            if q["episode"] != ep or q["family"] != family:
                continue
            share = float(q["params"]["share"])
            if not any(math.isclose(share, c) for c in caps):
                continue
            x = math.log(q["share_bytes"])

            def at(i: int, x: float = x, res: list[tuple[float, float, float]] = res
                   ) -> float:
                if not res or not math.log(res[0][0]) <= x <= math.log(res[-1][0]):
                    return math.nan
                return float(np.interp(x, [math.log(r[0]) for r in res], [r[i] for r in res]))

            uni = q["uniform_same_bytes"]["metrics"]
            vision = q["share_snapshots_per_entity"].get(VISION, 0.0)
            frames = round(vision * raw_frames[ep])
            out.append({
                "episode": ep, "dir": None, "variant": JUDGED, "cap": share, "fill": fill,
                "every_s": None, "sleep_every_s": None, "policy": None,
                "kept_share_bytes": q["share_bytes"], "kept_share_snapshots": q["share_snapshots"],
                "frames_kept": frames, "frames_raw": -1, "frames_lossy": 0, "vision_bytes": -1,
                "uniform_frames": -1, "where": q["metrics"]["where"], "where_uniform": uni["where"],
                "where_reservoir": at(1), "end": q["metrics"]["end"],
                "end_uniform": uni["end"], "end_reservoir": at(2),
                "end_asked": q["end"]["queries"], "end_correct": q["end"]["correct"],
                "end_categories": {}, "end_failures": [],
                "timings_s": {"wall_s": q["wall"]["lifetimes_s"]}})
    return out


def _pct(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"


def _key(p: dict[str, Any]) -> tuple[str, float, str]:
    return (p["episode"], p["cap"], "" if p["variant"] == NO_TIERS else p["variant"])


def report(points: list[dict[str, Any]], out: Path) -> str:
    points = sorted(points, key=_key)
    cats = [*CATEGORIES, LOSSY_MISSED]
    lines = ["# budget fill=4 with and without storage tiers", "",
             f"- machine: {platform.machine()}, {platform.python_version()}, written "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
             "- each run: `run_evaluation(EPISODE, POLICY, every_s, sleep_every_s)` as "
             "`robolethe evaluate` runs it; uniform / reservoir (mean of the draws) at the "
             "bytes the run kept, entity by entity", "",
             "| episode | cap | tiers | kept bytes | frames kept (lossy) | where | uniform | "
             "reservoir | end | uniform | reservoir | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in points:
        lines.append(
            f"| {p['episode']} | {100 * p['cap']:g} % | {p['variant']} | "
            f"{100 * p['kept_share_bytes']:.3f} % | {p['frames_kept']} ({p['frames_lossy']}) | "
            f"{_pct(p['where'])} | {_pct(p['where_uniform'])} | {_pct(p['where_reservoir'])} | "
            f"{p['end_correct']}/{p['end_asked']} | {_pct(p['end_uniform'])} | "
            f"{_pct(p['end_reservoir'])} | {p['timings_s']['wall_s']:.0f} |")
    lines += ["", "End-of-episode failures by category (`robolethe.eval.end_failures`; "
              f"`{LOSSY_MISSED}`: the detector finds the object on a kept frame's raw pixels, "
              "not on its lossy version):", "",
              "| episode | cap | tiers | correct | " + " | ".join(cats) + " |",
              "|" + "---|" * (4 + len(cats))]
    for p in points:
        if p["variant"] == JUDGED:  # that run did not diagnose its failures
            continue
        c = p["end_categories"]
        lines.append(f"| {p['episode']} | {100 * p['cap']:g} % | {p['variant']} | "
                     f"{p['end_correct']}/{p['end_asked']} | "
                     + " | ".join(str(c.get(k, 0)) for k in cats) + " |")
    # Where-last-seen averaged over the episodes that have every variant at a cap.
    lines += ["", "Where-last-seen, mean over the episodes each (variant, cap) ran on:", "",
              "| tiers | cap | episodes | kept bytes | where | end correct |",
              "|---|---|---|---|---|---|"]
    groups: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for p in points:
        groups.setdefault((p["variant"], p["cap"]), []).append(p)
    for (variant, cap), ps in sorted(groups.items(), key=lambda kv: (kv[0][0] != NO_TIERS,
                                                                       kv[0])):
        lines.append(f"| {variant} | {100 * cap:g} % | {', '.join(p['episode'] for p in ps)} | "
                     f"{100 * np.mean([p['kept_share_bytes'] for p in ps]):.3f} % | "
                     f"{_pct(float(np.mean([p['where'] for p in ps])))} | "
                     f"{sum(p['end_correct'] for p in ps)}/{sum(p['end_asked'] for p in ps)} |")
    text = "\n".join(lines) + "\n"
    (out / "tiers_curve.md").write_text(text)
    (out / "tiers_curve.json").write_text(json.dumps(points, indent=1))
    _plots(points, out)
    return text


def _plots(points: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    for episode in sorted({p["episode"] for p in points}):
        ps = [p for p in points if p["episode"] == episode]
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
        for ax, metric, title in ((axes[0], "where", "where-last-seen, queries every 10 s"),
                                  (axes[1], "end", "end of episode")):
            variants = sorted({p["variant"] for p in ps},
                              key=lambda v: (v not in (NO_TIERS, JUDGED), v))
            for v in variants:
                vs = sorted((p for p in ps if p["variant"] == v), key=lambda p: p["cap"])
                x = [100 * p["kept_share_bytes"] for p in vs]
                label = {NO_TIERS: "budget fill=4", JUDGED: "budget fill=4 (judged run)"}.get(
                    v, f"budget fill=4 + tiers {v}")
                line, = ax.plot(x, [100 * p[metric] for p in vs], "o-", label=label)
                ax.plot(x, [100 * p[f"{metric}_uniform"] for p in vs], "x:",
                        color=line.get_color(), alpha=0.6,
                        label=f"uniform at its bytes ({v})")
                ax.plot(x, [100 * p[f"{metric}_reservoir"] for p in vs], "+--",
                        color=line.get_color(), alpha=0.4,
                        label=f"reservoir at its bytes ({v})")
            ax.set_xscale("log")
            ticks = sorted({100 * p["cap"] for p in ps})
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_xlabel("kept bytes at the end (% of raw)")
            ax.set_ylabel("% correct")
            ax.set_title(f"{episode}: {title}")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"tiers_curve-{episode}.png", dpi=110)
        plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", nargs="*", type=Path)
    p.add_argument("--caps", type=lambda s: [float(x) / 100 for x in s.split(",")],
                   default=list(DEFAULT_CAPS), help="caps in %% of the raw bytes: 0.25,0.5,1")
    p.add_argument("--tiers", action="append", type=str, default=None,
                   help="a tiers variant CODEC:QUALITY:LOSSY_AFTER_S (repeat); "
                        "default webp:90:never, the one chosen on ep1-ep3 (README Storage tiers)")
    p.add_argument("--no-baseline", action="store_true",
                   help="skip the runs without tiers")
    p.add_argument("--fill", type=float, default=4.0)
    p.add_argument("--pose-cap", type=float, default=None,
                   help="the global pose's cap, %% of its raw bytes (the camera's cap smaller "
                        "by the difference; default: the cap's share, as the recording splits)")
    p.add_argument("--every", type=float, default=10.0)
    p.add_argument("--sleep-every", type=float, default=C.BUDGET_SLEEP_S)
    p.add_argument("--reservoir-draws", type=int, default=5)
    p.add_argument("-o", "--out", type=Path, default=Path("reports/tiers_curve"))
    p.add_argument("--force", action="store_true", help="rerun saved runs")
    p.add_argument("--judged", type=Path, default=None,
                   help="also show the budget fill=C points of this `experiment --curves` "
                        "results.json (without tiers) for the episodes saved here")
    p.add_argument("-q", "--quiet", action="store_true")
    args = p.parse_args(argv)
    variants = list(args.tiers or ["webp:90:never"])
    for v in variants:
        parse_variant(v)
    if not args.no_baseline:
        variants.insert(0, NO_TIERS)
    runs = args.out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    for folder in args.episodes:
        for share in args.caps:
            for v in variants:
                pose = "" if args.pose_cap is None else f"-pose{args.pose_cap:g}"
                path = runs / f"{folder.name}--{v.replace(':', '-')}{pose}--{100 * share:g}.json"
                if path.is_file() and not args.force:
                    continue
                point = run_point(folder, share, args.fill, v, args.every, args.sleep_every,
                                  args.reservoir_draws, args.quiet,
                                  None if args.pose_cap is None else args.pose_cap / 100)
                path.write_text(json.dumps(point, indent=1))
                print(f"{folder.name} cap {100 * share:g} % tiers {v}: kept "
                      f"{100 * point['kept_share_bytes']:.3f} %, {point['frames_kept']} frames "
                      f"({point['frames_lossy']} lossy); where {_pct(point['where'])} "
                      f"(uniform {_pct(point['where_uniform'])}, reservoir "
                      f"{_pct(point['where_reservoir'])}); end {point['end_correct']}/"
                      f"{point['end_asked']} {dict(point['end_categories'])}; "
                      f"{point['timings_s']['wall_s']:.0f} s", flush=True)
    points = [json.loads(f.read_text()) for f in sorted(runs.glob("*.json"))]
    if args.judged is not None and points:
        points += judged_points(args.judged, sorted({q["episode"] for q in points}),
                                args.caps, args.fill)
    if points:
        print(report(points, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
