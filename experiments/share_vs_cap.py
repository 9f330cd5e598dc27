"""A share budget against an exact cap, over query time (issue 12, question A).

The preset ``budget-1pct`` says "keep 1 % of what was recorded" (``bytes = "1%"``, a share
of the raw bytes seen *so far*); the ``budget fill=4`` family of ``experiment --curves``
says "keep at most N bytes", N being 1 % of the whole recording's bytes (an absolute cap per
entity, :func:`robolethe.eval.curves.fill_policy`). Both keep 4 % online and evict by value
at every sleep. This script replays each episode through both (and variants that isolate
one difference at a time), asks where-last-seen every ``--every`` seconds, and prints, per
stretch of query time, the accuracy and the bytes the memory held then (as a share of the
raw bytes recorded by then), beside uniform subsampling at each method's own end bytes.

Variants (``--variants``, comma-separated):

- ``preset``: the preset ``budget-1pct`` (a share for the cameras, one for the robot state).
- ``cap``: ``budget fill=4`` at 1 % (``fill_policy(share_caps(raw, 0.01), 0.04, ...)``).
- ``share-entity``: the cap's policy with each entity's cap replaced by ``bytes = "1%"``,
  ``fill = 4`` (a share per entity): the preset's target, the cap's split.

Run (one at a time on a shared machine; each replay takes 30-90 s on a 512 s episode)::

    nice -n 19 .venv/bin/python experiments/share_vs_cap.py data/episodes/ep1 \\
        data/episodes/ep2 data/episodes/ep3 -o reports/endanswers

Writes ``OUT/share_vs_cap-EPISODE-VARIANT.json`` (per query time: queries, correct, bytes
held) and ``.npz`` (the lifetimes of the camera and the pose, for
:mod:`robolethe.eval.end_failures`), and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.eval import curves as C  # noqa: E402
from robolethe.eval import queries as Q  # noqa: E402
from robolethe.eval.evaluate import byte_shares  # noqa: E402
from robolethe.policy import Policy  # noqa: E402

SHARE = 0.01
FILL = 4.0
VARIANTS = ("preset", "cap", "share-entity")
#: Query-time stretches of the printed table, as fractions of the episode.
STRETCHES = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0))


def share_entity_policy(raw: Q.RawEpisode, share: float = SHARE, fill: float = FILL) -> Policy:
    """``fill_policy``'s per-entity rules with a share per entity instead of a byte cap."""
    rules = []
    for eid in sorted(raw.times):
        compared = '\nfields = ["image"]' if eid.startswith("Vision") else ""
        rules.append(f"""
[[rule]]
match = "{eid}"
[rule.budget]
bytes = "{100 * share:g}%"
fill = {fill:g}
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2{compared}
""")
    text = (f'name = "share-entity"\n[budget]\nbytes = "{100 * share:g}%"\n'
            + "".join(rules))
    return Policy.from_toml(text, origin="share-entity")


def policy_of(variant: str, raw: Q.RawEpisode) -> Policy:
    if variant == "preset":
        return Policy.load("budget-1pct")
    if variant == "cap":
        return C.fill_policy(C.share_caps(raw, SHARE), min(1.0, FILL * SHARE), C.fill_rates(raw),
                             name=variant)
    if variant == "share-entity":
        return share_entity_policy(raw)
    raise SystemExit(f"error: unknown variant {variant!r} (known: preset, cap, share-entity)")


def alive_bytes(life: Q.Lifetimes, raw: Q.RawEpisode, queries: Q.Times) -> dict[str, list[float]]:
    """Per entity, the bytes it held at each query time (raw mean bytes per snapshot) over
    the raw bytes it recorded by then."""
    out = {}
    for eid, lt in life.entities.items():
        mean = raw.mean_nbytes(eid)
        held = np.array([int(lt.alive(int(q)).sum()) for q in queries]) * mean
        seen = np.searchsorted(lt.times, queries, side="right") * mean
        out[eid] = [round(float(h / s), 6) if s else 0.0 for h, s in zip(held, seen, strict=True)]
    return out


def run_one(folder: Path, variant: str, every_s: float, sleep_s: float, out: Path,
            raw: Q.RawEpisode, detections: Q.FrameDetections) -> dict[str, Any]:
    pol = policy_of(variant, raw)
    start = time.perf_counter()
    life = Q.policy_lifetimes(raw, pol, sleep_every_s=sleep_s)
    replay_s = time.perf_counter() - start
    result = Q.evaluate(life, raw, detections, every_s=every_s, episode=folder.name)
    shares = byte_shares(result)
    uniform = Q.evaluate(Q.uniform_lifetimes(raw, shares), raw, detections, every_s=every_s,
                         episode=folder.name)
    reservoir = Q.evaluate(Q.reservoir_lifetimes(raw, shares, seed=0), raw, detections,
                           every_s=every_s, episode=folder.name)
    queries = result.query_times_ns
    data = {
        "episode": folder.name, "variant": variant, "policy": pol.name,
        "every_s": every_s, "sleep_every_s": sleep_s, "replay_s": round(replay_s, 1),
        "load_average": os.getloadavg()[0],
        "share_bytes": result.share_bytes, "share_bytes_per_entity": shares,
        "peak_over_end": result.peak_over_end,
        "query_s": [round((int(q) - raw.start_ns) / 1e9, 3) for q in queries],
        "per_query": result.where.per_query.tolist(),
        "uniform_per_query": uniform.where.per_query.tolist(),
        "reservoir_per_query": reservoir.where.per_query.tolist(),
        "alive_share_bytes": [round(float(v), 6) for v in result.alive_share_bytes],
        "uniform_alive_share_bytes": [round(float(v), 6) for v in uniform.alive_share_bytes],
        "reservoir_alive_share_bytes": [round(float(v), 6)
                                        for v in reservoir.alive_share_bytes],
        "alive_share_per_entity": alive_bytes(life, raw, queries),
        "where": result.where.accuracy, "uniform_where": uniform.where.accuracy,
        "reservoir_where": reservoir.where.accuracy,
    }
    stem = out / f"share_vs_cap-{folder.name}-{variant}"
    stem.with_suffix(".json").write_text(json.dumps(data, indent=1))
    arrays = {}
    for eid, lt in life.entities.items():
        key = "vision" if eid == raw.vision_id else "pose" if eid == raw.pose_id else None
        if key is not None:
            arrays[f"{key}_stored"], arrays[f"{key}_died"] = lt.stored, lt.died
    np.savez_compressed(stem.with_suffix(".npz"), sleeps_ns=np.array(life.sleeps_ns), **arrays)
    return data


def table(runs: list[dict[str, Any]]) -> str:
    """Per stretch of query time: where-last-seen accuracy and bytes held, each variant."""
    lines = []
    head = "| variant | end bytes | where (all) | " + " | ".join(
        f"{int(100 * a)}-{int(100 * b)} % of the episode" for a, b in STRETCHES) + " |"
    lines.append(head)
    lines.append("|" + "---|" * (3 + len(STRETCHES)))
    for r in runs:
        pq = np.array(r["per_query"])
        un = np.array(r["uniform_per_query"])
        held = np.array(r["alive_share_bytes"])
        t = np.array(r["query_s"])
        frac = t / t[-1]
        cells = []
        for a, b in STRETCHES:
            sel = (frac > a) & (frac <= b)
            acc = pq[sel, 1].sum() / max(1, pq[sel, 0].sum())
            uacc = un[sel, 1].sum() / max(1, un[sel, 0].sum())
            cells.append(f"{100 * acc:.1f} % (uniform {100 * uacc:.1f}) at "
                         f"{100 * held[sel].mean():.2f} %")
        lines.append(f"| {r['episode']} {r['variant']} | {100 * r['share_bytes']:.3f} % | "
                     f"{100 * r['where']:.1f} % (uniform {100 * r['uniform_where']:.1f}, "
                     f"reservoir {100 * r['reservoir_where']:.1f}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    """Per episode: where-last-seen accuracy (10 s bins of query time) and bytes held over
    query time, each variant."""
    from matplotlib.figure import Figure

    episodes = sorted({r["episode"] for r in runs})
    fig = Figure(figsize=(5 * len(episodes), 7), layout="constrained")
    axes = fig.subplots(2, len(episodes), squeeze=False, sharex="col")
    for col, ep in enumerate(episodes):
        acc_ax, held_ax = axes[0][col], axes[1][col]
        for r in (r for r in runs if r["episode"] == ep):
            t = np.array(r["query_s"])
            pq = np.array(r["per_query"], dtype=float)
            acc = np.divide(pq[:, 1], pq[:, 0], out=np.full(len(t), np.nan), where=pq[:, 0] > 0)
            acc_ax.plot(t, 100 * acc, label=f"{r['variant']} ({100 * r['where']:.1f} %)")
            held_ax.plot(t, 100 * np.array(r["alive_share_bytes"]), label=r["variant"])
        acc_ax.set_title(ep)
        acc_ax.set_ylabel("where-last-seen correct at t (%)")
        held_ax.set_ylabel("bytes held at t / raw bytes recorded by t (%)")
        held_ax.set_xlabel("query time t (s of episode)")
        acc_ax.legend(fontsize=8)
        held_ax.legend(fontsize=8)
    fig.savefig(path, dpi=90)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", nargs="+", type=Path)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--every", type=float, default=10.0, help="seconds between query times")
    p.add_argument("--sleep-every", type=float, default=C.BUDGET_SLEEP_S)
    p.add_argument("-o", "--out", type=Path, default=Path("reports/endanswers"))
    p.add_argument("--table-only", action="store_true",
                   help="print the table from the JSON files already in OUT")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    runs = []
    for folder in args.episodes:
        raw = None
        for variant in variants:
            stem = args.out / f"share_vs_cap-{folder.name}-{variant}.json"
            if args.table_only:
                if stem.is_file():
                    runs.append(json.loads(stem.read_text()))
                continue
            if raw is None:
                raw = Q.load_raw(folder)
                detections = Q.detect_frames(raw, C._detector_for(folder), progress=False)
            r = run_one(folder, variant, args.every, args.sleep_every, args.out, raw, detections)
            print(f"{folder.name} {variant}: bytes {100 * r['share_bytes']:.3f} %, where "
                  f"{100 * r['where']:.1f} % (uniform {100 * r['uniform_where']:.1f}, reservoir "
                  f"{100 * r['reservoir_where']:.1f}), replay {r['replay_s']} s", flush=True)
            runs.append(r)
    print(table(runs))
    if runs:
        plot(runs, args.out / "share_vs_cap.png")
        print(f"plot: {args.out / 'share_vs_cap.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
