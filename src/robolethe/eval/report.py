"""The experiment's report: Table I beside the paper's, Fig. 4 and a kept-share chart."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from robolethe.eval.rows import ROWS

_NAMES = {"frequency": "δ_wait", "mse": "d_min", "cosine": "d_min", "decay": "a_min",
          "latent": "a_min,lat"}


def _params(p: dict[str, float]) -> str:
    return ", ".join(f"{_NAMES[k]} {v:g}" for k, v in p.items())


def _pct(x: float) -> str:
    return f"{100 * x:.2f} %"


def table_rows(results: dict[str, Any]) -> list[dict[str, Any]]:
    """One summary per Table I row, over the episodes."""
    finals: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for m in results["final"]:
        finals[m["row"]].append(m)
    uniform: dict[int, list[dict[str, Any]]] = defaultdict(list)
    for m in results["uniform"]:
        uniform[m["row"]].append(m)
    durations = {e["name"]: e["duration_s"] for e in results["episodes"]}
    out = []
    for number in sorted(finals):
        ms = finals[number]
        row = ROWS[number]
        shares = [m["share"]["total"] for m in ms]
        bshares = [m["share_bytes"]["total"] for m in ms]
        out.append({
            "row": number, "label": row.label(),
            "params": sorted({_params(m["params"]) for m in ms}),
            "all_100": all(m["stage"] == "final" and m["score"]["correct"] == m["score"]["total"]
                           for m in ms),
            "correct": sum(m["score"]["correct"] for m in ms),
            "total": sum(m["score"]["total"] for m in ms),
            "kept_best": min(shares), "kept_avg": float(np.mean(shares)),
            "vision_avg": float(np.mean([m["share"].get("Vision", np.nan) for m in ms])),
            "state_avg": float(np.mean([m["share"].get("RobotState", np.nan) for m in ms])),
            "bytes_best": min(bshares), "bytes_avg": float(np.mean(bshares)),
            "online_s": float(np.mean([m["online_s"] for m in ms])),
            "online_share": float(np.mean([m["online_s"] / durations[m["episode"]] for m in ms])),
            "offline_s": float(np.mean([m["offline_s"] for m in ms])),
            "uniform_correct": sum(m["score"]["correct"] for m in uniform[number]),
            "paper_best": row.paper_best / 100, "paper_avg": row.paper_average / 100,
            "paper_online_s": row.paper_online_s, "paper_offline_s": row.paper_offline_s,
        })
    return out


def write_report(results: dict[str, Any], out: Path, extra: dict[str, Any] | None = None) -> Path:
    """Write ``results.json``, ``report.md`` and the plots into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({**results, **(extra or {})}, indent=1))
    rows = table_rows(results)
    fig4 = plot_fig4(results, out / "fig4_mse_dmin.png")
    plot_kept(rows, out / "kept_share.png")
    n_eps = len(results["episodes"])
    lines = ["# Object localization with forgetting: Table I reproduced", ""]
    if extra:
        for key, value in extra.items():
            if isinstance(value, (str, int, float)):
                lines.append(f"- {key}: {value}")
        lines.append("")
    lines += [f"{n_eps} episode(s): " + ", ".join(
        f"{e['name']} ({e['duration_s']:g} s, reference finds "
        f"{sum(v is not None for v in e['reference'].values())}/{len(e['reference'])} objects)"
        for e in results["episodes"]), "",
        "Kept = stored snapshots over recorded snapshots (both memories), as the paper counts "
        "size; bytes = stored bytes over the raw episode's stored bytes (PNG images). "
        "Each row's setting is the most aggressive one that finds every object correctly "
        f"(within {results['tolerance_m']} m of the no-forgetting answer) on each episode "
        "(`figures_from` above says which run gives its figures). Online s = wall time in "
        "the online filters; offline s = `sleep` wall time. Uniform = evenly spaced "
        "snapshots at the same kept share.", "",
        "| row | mechanisms | setting(s) | 100 %? | correct | kept best | kept avg | vision avg "
        "| bytes avg | online s (share) | offline s | uniform correct | paper best | paper avg "
        "| paper online s | paper offline s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        paper_on = "<0.01" if r["paper_online_s"] is None else f"{r['paper_online_s']:g}"
        lines.append(
            f"| {r['row']} | {r['label']} | {'; '.join(r['params'])} | "
            f"{'yes' if r['all_100'] else '**no**'} | {r['correct']}/{r['total']} | "
            f"{_pct(r['kept_best'])} | {_pct(r['kept_avg'])} | {_pct(r['vision_avg'])} | "
            f"{_pct(r['bytes_avg'])} | {r['online_s']:.2f} ({100 * r['online_share']:.2f} %) | "
            f"{r['offline_s']:.1f} | {r['uniform_correct']}/{r['total']} | "
            f"{_pct(r['paper_best'])} | {_pct(r['paper_avg'])} | {paper_on} | "
            f"{r['paper_offline_s']:g} |")
    lines += ["", "![kept share](kept_share.png)", "",
              "## Fig. 4: online MSE similarity (n = 2) against d_min", "",
              "| d_min | correct | incorrect | not found | kept (vision) |",
              "|---|---|---|---|---|"]
    for d, c, i, nf, k in fig4:
        lines.append(f"| {d:g} | {c} | {i} | {nf} | {_pct(k)} |")
    lines += ["", "![Fig. 4](fig4_mse_dmin.png)", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def plot_fig4(results: dict[str, Any], path: Path) -> list[tuple[float, int, int, int, float]]:
    """Correct / incorrect / not found against MSE d_min (row 2's sweep, summed over episodes)."""
    by_d: dict[float, list[int | float]] = defaultdict(lambda: [0, 0, 0, 0.0, 0])
    seen: set[tuple[str, float]] = set()
    for m in results["sweep"]:
        # The paper's own setting is in the sweep too when it lies on the grid: count it once.
        if m["row"] == 2 and (m["episode"], m["params"]["mse"]) not in seen:
            seen.add((m["episode"], m["params"]["mse"]))
            acc = by_d[m["params"]["mse"]]
            acc[0] += m["score"]["correct"]
            acc[1] += m["score"]["incorrect"]
            acc[2] += m["score"]["not_found"]
            acc[3] += m["share"].get("Vision", 0.0)
            acc[4] += 1
    rows = [(d, int(v[0]), int(v[1]), int(v[2]), v[3] / max(1, v[4]))
            for d, v in sorted(by_d.items())]
    if rows:
        # The object API draws without pyplot's global state or an interactive backend.
        fig = Figure(figsize=(7, 4))
        ax = fig.subplots()
        d = [r[0] for r in rows]
        for k, label, colour in ((1, "correct", "tab:green"), (2, "incorrect", "tab:orange"),
                                 (3, "not found", "tab:red")):
            ax.plot(d, [r[k] for r in rows], marker="o", label=label, color=colour)
        ax.set_xscale("log")
        ax.set_xlabel("MSE d_min (n = 2)")
        ax.set_ylabel("objects (summed over episodes)")
        ax.set_title("Similarity-based online forgetting (cf. the paper's Fig. 4)")
        ax2 = ax.twinx()
        ax2.plot(d, [100 * r[4] for r in rows], ls="--", color="grey", label="kept images %")
        ax2.set_ylabel("kept images (%)")
        ax.legend(loc="center left")
        fig.tight_layout()
        fig.savefig(path, dpi=120)
    return rows


def plot_kept(rows: list[dict[str, Any]], path: Path) -> None:
    """Bar chart: kept share per Table I row, robolethe beside the paper."""
    if not rows:
        return
    fig = Figure(figsize=(10, 4))
    ax = fig.subplots()
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [100 * r["kept_avg"] for r in rows], 0.4, label="robolethe (avg)",
           color=["tab:blue" if r["all_100"] else "lightgrey" for r in rows])
    ax.bar(x + 0.2, [100 * r["paper_avg"] for r in rows], 0.4, label="paper (avg)",
           color="tab:orange")
    ax.set_xticks(x, [str(r["row"]) for r in rows])
    ax.set_xlabel("Table I row (grey: no setting kept 100 % correct)")
    ax.set_ylabel("kept snapshots (%)")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
