"""The report of :mod:`robolethe.eval.curves`: ``curves.png``, a markdown table, results.json."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.eval.curves import AUC_METRICS, CURVE_ROWS, METRICS

#: The metrics plotted, one row of panels each.
PLOTTED = ("where", "history_where", "end", "scene_f1", "pose_p95_m")

_SHORT = {"where": "where-last-seen", "end": "end task", "scene_f1": "scene F1",
          "scene_recall": "scene recall", "scene_precision": "scene precision",
          "pose_median_m": "pose median", "pose_p95_m": "pose p95",
          "history_where": "history where-last-seen", "history_pose_p95_m": "history pose p95"}


def _pct(x: float | None, digits: int = 2) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:.{digits}f} %"


def _num(x: float | None, fmt: str = ".3f") -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, fmt)


def _value(key: str, x: float | None) -> str:
    return _num(x, ".3f") + " m" if key.endswith("_m") and x is not None else _pct(x, 1)


def report_episodes(results: Mapping[str, Any]) -> list[str]:
    """The episodes the report's means are over: the test episodes, else all."""
    return list(results.get("test") or [e["name"] for e in results["episodes"]])


def _mean(values: Iterable[float | None]) -> float | None:
    vs = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vs)) if vs else None


def mean_points(results: Mapping[str, Any], episodes: Sequence[str]
                ) -> dict[str, dict[str, Any]]:
    """Per setting key: its shares and metrics averaged over ``episodes`` (only settings
    with a point on every one of them)."""
    wanted = set(episodes)
    by_key: dict[str, list[Mapping[str, Any]]] = {}
    for p in results["points"]:
        if p["episode"] in wanted:
            by_key.setdefault(p["key"], []).append(p)
    out: dict[str, dict[str, Any]] = {}
    for key, ps in by_key.items():
        if len(ps) != len(wanted):
            continue
        first = ps[0]
        uniform = [p["uniform_same_bytes"] for p in ps if p.get("uniform_same_bytes")]
        out[key] = {
            "family": first["family"], "key": key, "params": first["params"],
            "paper": first["paper"], "row": first["row"],
            "share_bytes": _mean(p["share_bytes"] for p in ps),
            "share_snapshots": _mean(p["share_snapshots"] for p in ps),
            "mean_alive_share_bytes": _mean(p.get("mean_alive_share_bytes") for p in ps),
            "metrics": {m: _mean(p["metrics"].get(m) for p in ps) for m in METRICS},
            "uniform": {m: _mean(u["metrics"].get(m) for u in uniform) for m in METRICS}
            if len(uniform) == len(ps) else None,
            "lifetimes_s": _mean(p["wall"]["lifetimes_s"] for p in ps),
        }
    return out


def _line_families(families: Iterable[str]) -> list[str]:
    keep = []
    for f in families:
        if f in ("uniform", "reservoir") or not f.startswith("table1-"):
            keep.append(f)
        elif int(f.split("-", 1)[1]) in CURVE_ROWS:
            keep.append(f)
    return keep


def plot_curves(results: Mapping[str, Any], path: Path,
                episodes: Sequence[str] | None = None, title: str | None = None) -> None:
    """One row of panels per metric of :data:`PLOTTED`: against kept bytes (log x) and
    against kept snapshots (log x); one line per family (means over ``episodes`` per
    setting), the paper's Table I settings starred with their row number."""
    from matplotlib.figure import Figure

    eps = list(episodes) if episodes is not None else report_episodes(results)
    pts = mean_points(results, eps)
    families = list(dict.fromkeys(p["family"] for p in pts.values()))
    lines = _line_families(families)
    fig = Figure(figsize=(13, 3.4 * len(PLOTTED)))
    axes = fig.subplots(len(PLOTTED), 2, squeeze=False)
    palette = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown",
               "tab:pink", "tab:olive", "tab:cyan", "gold", "navy", "teal"]
    colours: dict[str, str] = {"uniform": "black", "reservoir": "grey"}
    for f in lines:
        if f not in colours:
            colours[f] = palette[(len(colours) - 2) % len(palette)]
    for f in families:
        colours.setdefault(f, "white")  # rows drawn only at their paper setting
    for r, metric in enumerate(PLOTTED):
        for c, xkey in enumerate(("share_bytes", "share_snapshots")):
            ax = axes[r][c]
            for family in lines:
                fam = sorted((p for p in pts.values() if p["family"] == family
                              and p[xkey] and p["metrics"][metric] is not None),
                             key=lambda p: p[xkey])
                if not fam:
                    continue
                x = [p[xkey] for p in fam]
                y = [p["metrics"][metric] for p in fam]
                style = "--" if family in ("uniform", "reservoir") else "-"
                ax.plot(x, y, style, marker=".", color=colours[family], label=family, lw=1.4)
            for p in pts.values():
                if p["paper"] and p[xkey] and p["metrics"][metric] is not None:
                    ax.plot([p[xkey]], [p["metrics"][metric]], marker="*", ms=11, ls="",
                            color=colours[p["family"]], markeredgecolor="black", mew=0.5)
                    ax.annotate(str(p["row"]), (p[xkey], p["metrics"][metric]),
                                textcoords="offset points", xytext=(4, 3), fontsize=7)
            ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.25)
            ax.set_xlabel("kept bytes (share of raw)" if c == 0
                          else "kept snapshots (share of raw)")
            ax.set_ylabel(_SHORT[metric] + (" (m)" if metric.endswith("_m") else ""))
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.suptitle(title or f"accuracy against storage, mean over {', '.join(eps)} "
                 "(★: the paper's Table I settings, with their row)", fontsize=10, y=0.995)
    fig.legend(handles, labels, loc="upper center", ncol=min(8, max(1, len(labels))),
               fontsize=8, bbox_to_anchor=(0.5, 0.978))
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=110)


def _auc_lines(results: Mapping[str, Any]) -> list[str]:
    eps = report_episodes(results)
    mean = results["auc_mean"]
    families = list(dict.fromkeys(p["family"] for p in results["points"]))
    counts: dict[str, int] = {}
    for s in results["settings"]:
        counts[s["family"]] = counts.get(s["family"], 0) + 1
    lines = [
        "## Area under the accuracy–bytes curve, relative to uniform", "",
        "For each method (a family of settings) and episode, its points (kept byte share "
        "at the end of the episode, metric) are joined by straight lines in log10(share); "
        "the area is the mean of that curve over the byte range it shares with uniform "
        "subsampling's curve (from the larger of the two smallest shares to the smaller of "
        "the two largest; one point: its value), and the number below is that area over "
        "uniform's area on the same range (`queries.storage_auc`, method against uniform "
        "alone, so each method is compared on its own range). 1 = as good as keeping "
        "evenly spaced snapshots of the same bytes; above 1 better. The two \"at peak "
        "bytes\" columns put each point at the most bytes its memory held at any time "
        "instead (between two sleeps included; uniform and reservoir never hold more than "
        "at the end): the fair measure for methods that forget only at their sleeps. "
        "Pose p95 is an error "
        "(uniform's can be 0 m, so a ratio is undefined): its column is the difference of "
        "the areas, method minus uniform, in metres (below 0 better). Means over " +
        ", ".join(eps) + " (per episode in results.json).", "",
        "| method | settings | " + " | ".join(
            _SHORT[m] + (" Δ (m)" if not METRICS[m].higher_is_better else "")
            for m in AUC_METRICS) + " | where-last-seen rel. reservoir | "
        "at peak bytes: rel. uniform | rel. reservoir | byte range (first episode) |",
        "|---|---|" + "---|" * len(AUC_METRICS) + "---|---|---|---|"]
    first = eps[0] if eps else None
    for family in families:
        cells = []
        for m in AUC_METRICS:
            got = mean[m].get(family, {})
            cells.append(_num(got.get("relative"), ".3f") if METRICS[m].higher_is_better
                         else _num(got.get("difference"), "+.3f"))
        rng = "–"
        if first is not None:
            a = results["auc"].get(first, {}).get("where", {}).get(family, {})
            if "lo_share" in a:
                rng = f"{_pct(a['lo_share'])} – {_pct(a['hi_share'])}"
            elif "error" in a:
                rng = "no overlap"
        cells.append(_num(mean["where"].get(family, {}).get("relative_reservoir"), ".3f"))
        peak = results.get("auc_peak_mean", {}).get(family, {})
        cells.append(_num(peak.get("relative_uniform"), ".3f"))
        cells.append(_num(peak.get("relative_reservoir"), ".3f"))
        lines.append(f"| {family} | {counts.get(family, 0)} | " + " | ".join(cells) +
                     f" | {rng} |")
    return lines


def _interp_share(points: Sequence[Mapping[str, Any]], share: float, metric: str
                  ) -> float | None:
    """A family's metric at ``share``, linear in log10(share) between its points (None
    outside their range)."""
    pts = sorted((p["share_bytes"], p["metrics"].get(metric)) for p in points
                 if p["share_bytes"] and p["metrics"].get(metric) is not None)
    if not pts or not pts[0][0] <= share <= pts[-1][0]:
        return None
    x = np.log10([a for a, _ in pts])
    return float(np.interp(math.log10(share), x, [b for _, b in pts]))


def budget_choice(results: Mapping[str, Any]) -> str | None:
    """The budget family (fill factor) with the best mean where-last-seen area relative to
    uniform's over the *training* episodes, at the most bytes each memory held (the fair
    measure for a memory that overshoots its cap between sleeps; at the end bytes where the
    results have no peak areas). None without budget families or training episodes."""
    fams = [f for f in dict.fromkeys(p["family"] for p in results["points"])
            if f.startswith("budget ")]
    peak = results.get("auc_peak")
    best: tuple[float, str] | None = None
    for f in fams:
        rel = _mean(peak.get(e, {}).get(f, {}).get("relative_uniform")
                    for e in results["train"]) if peak else \
            _mean(results["auc"].get(e, {}).get("where", {}).get(f, {}).get("relative")
                  for e in results["train"])
        if rel is not None and (best is None or rel > best[0]):
            best = (rel, f)
    return None if best is None else best[1]


def _budget_lines(results: Mapping[str, Any]) -> list[str]:
    chosen = budget_choice(results)
    fams = [f for f in dict.fromkeys(p["family"] for p in results["points"])
            if f.startswith("budget ")]
    if not fams:
        return []
    eps = report_episodes(results)
    lines = ["## Budgets on the report episodes", "",
             "Budgeted forgetting at each byte budget (a cap: the share of the episode's raw "
             "bytes the memory may hold), against uniform subsampling at the bytes it kept "
             "(every n-th snapshot of each entity) and reservoir sampling at those bytes "
             "(interpolated on its curve). The fill factor C was chosen on the training "
             f"episodes ({', '.join(results['train']) or 'none'}) by the area under the "
             "where-last-seen curve at the most bytes held, relative to uniform's: "
             f"**{chosen or 'none'}**. Peak = the most the memory held "
             "between two sleeps over what it holds at the end; \"at peak\" = uniform and "
             "reservoir given that most (interpolated on their curves).", "",
             "| episode | method | budget | kept bytes | peak | where | uniform | reservoir | "
             "uniform at peak | reservoir at peak | end task | uniform | reservoir | scene F1 | "
             "uniform | reservoir |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for e in eps:
        res = [p for p in results["points"] if p["episode"] == e and p["family"] == "reservoir"]
        uni = [p for p in results["points"] if p["episode"] == e and p["family"] == "uniform"]
        for f in fams:
            for p in sorted((p for p in results["points"]
                             if p["episode"] == e and p["family"] == f),
                            key=lambda p: p["params"].get("share", 0)):
                u = (p.get("uniform_same_bytes") or {}).get("metrics") or {}
                cells = []
                peak = p["share_bytes"] * (p.get("peak_over_end") or 1.0)
                for m in ("where", "end", "scene_f1"):
                    cells += [_value(m, p["metrics"].get(m)), _value(m, u.get(m)),
                              _value(m, _interp_share(res, p["share_bytes"], m))]
                    if m == "where":
                        cells += [_value(m, _interp_share(uni, peak, m)),
                                  _value(m, _interp_share(res, peak, m))]
                mark = " (chosen)" if f == chosen else ""
                lines.append(f"| {e} | {f}{mark} | {_pct(p['params'].get('share'))} | "
                             f"{_pct(p['share_bytes'], 3)} | "
                             f"{_num(p.get('peak_over_end'), '.2f')}× | " +
                             " | ".join(cells) + " |")
    return lines


def _curve_table(results: Mapping[str, Any]) -> list[str]:
    eps = report_episodes(results)
    pts = mean_points(results, eps)
    lines = ["## Every setting", "",
             f"Means over {', '.join(eps)}. Kept = at the end of the episode; alive = the byte "
             "share the memory held at the query times (offline policies hold up to "
             "`sleep_every_s` of unfiltered snapshots between sleeps). Uniform at = uniform "
             "subsampling at this setting's kept bytes on the same episode.", "",
             "| setting | paper | kept bytes | kept snapshots | alive bytes | where | end | "
             "scene F1 | pose p95 | uniform at: where | end | scene F1 | pose p95 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in pts.values():
        m, u = p["metrics"], p["uniform"]
        ucells = " | ".join(_value(k, u[k]) for k in ("where", "end", "scene_f1",
                                                       "pose_p95_m")) if u else "– | – | – | –"
        lines.append(
            f"| {p['key']} | {'★' if p['paper'] else ''} | {_pct(p['share_bytes'], 3)} | "
            f"{_pct(p['share_snapshots'], 3)} | {_pct(p['mean_alive_share_bytes'], 3)} | "
            f"{_value('where', m['where'])} | {_value('end', m['end'])} | "
            f"{_value('scene_f1', m['scene_f1'])} | {_value('pose_p95_m', m['pose_p95_m'])} | "
            f"{ucells} |")
    return lines


def _held_out_lines(results: Mapping[str, Any]) -> list[str]:
    train, test = results["train"], results["test"]
    lines = ["## Held-out choice", "",
             f"Chosen on the training episodes ({', '.join(train) or 'none'}) only: the most "
             "aggressive setting (smallest mean kept share of snapshots there) whose metric "
             "reaches the target on every training episode. Reported on the test episodes "
             f"({', '.join(test) or 'none'}): its value, kept bytes, and uniform subsampling "
             "at the same bytes on that episode.", "",
             "| method | criterion | chosen setting | train (min) |" +
             "".join(f" {e}: kept bytes, value (uniform) |" for e in test),
             "|---|---|---|---|" + "---|" * len(test)]
    for h in results["held_out"]:
        crit = f"{_SHORT[h['criterion']]} ≥ {_pct(h['target'], 0)}"
        if h["setting"] is None:
            lines.append(f"| {h['family']} | {crit} | none reaches it on all | – |" +
                         " |" * len(test))
            continue
        train_min = min((r["value"] for r in h["train"] if r["value"] is not None),
                        default=None)
        cells = []
        by_ep = {r["episode"]: r for r in h["test"]}
        for e in test:
            r = by_ep.get(e)
            if r is None:
                cells.append("–")
                continue
            u = r["uniform_same_bytes"]
            uv = _value(h["criterion"], u["value"]) if u else "–"
            mark = "" if r["passes"] else " ✗"
            cells.append(f"{_pct(r['share_bytes'], 3)}, "
                         f"{_value(h['criterion'], r['value'])}{mark} ({uv})")
        setting = h["setting"].removeprefix(h["family"]).strip() or h["setting"]
        lines.append(f"| {h['family']} | {crit} | {setting} | "
                     f"{_value(h['criterion'], train_min)} | " + " | ".join(cells) + " |")
    return lines


def _table1_lines(results: Mapping[str, Any]) -> list[str]:
    lines = ["## Table I: oracle, leave-one-episode-out, held-out", "",
             "Per row and criterion. Oracle: on each episode, the most aggressive setting "
             "reaching the target on that episode itself (the reference experiment's "
             "protocol), kept snapshots averaged over the training episodes. LOO: on each "
             "training episode, the setting chosen on the other training episodes; reported "
             "on the left-out one (passes = episodes where it still reaches the target). "
             "Held-out: chosen on all training episodes, reported on the test episodes; "
             "uniform = uniform subsampling at the same bytes on those episodes.", "",
             "| row | mechanisms | criterion | oracle kept snaps (train) | oracle passes | "
             "LOO kept snaps | LOO passes | held-out setting | held-out kept snaps (test) | "
             "held-out passes | uniform passes |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in results["table1"]:
        crit = f"{_SHORT[t['criterion']]} ≥ {_pct(t['target'], 0)}"
        oracle_train = [o for o in t["oracle"] if o["split"] == "train"]
        o_found = [o for o in oracle_train if o["setting"] is not None]
        loo = [r for r in t["loo"] if r["setting"] is not None and "passes" in r]
        held = t["held_out"]
        u_pass = sum(bool(r["uniform_same_bytes"] and r["uniform_same_bytes"]["passes"])
                     for r in held)
        can_loo = any(r["chosen_on"] for r in t["loo"])
        loo_passes = f"{sum(r['passes'] for r in loo)}/{len(t['loo'])}" if can_loo else "n/a"
        setting = "–" if t["held_out_setting"] is None else \
            t["held_out_setting"].removeprefix(f"table1-{t['row']}").strip()
        lines.append(
            f"| {t['row']} | {t['label']} | {crit} | "
            f"{_pct(_mean(o['share_snapshots'] for o in o_found))} | "
            f"{len(o_found)}/{len(oracle_train)} | "
            f"{_pct(_mean(r['share_snapshots'] for r in loo)) if loo else 'n/a'} | "
            f"{loo_passes} | {setting} | "
            f"{_pct(_mean(r['share_snapshots'] for r in held)) if held else '–'} | "
            f"{sum(r['passes'] for r in held)}/{len(held)} | {u_pass}/{len(held)} |")
    return lines


def timing_summary(results: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Per episode: fixed costs and, per family, settings run and the summed wall seconds of
    their lifetimes (online stages counted once, where first used) and queries."""
    out: dict[str, dict[str, Any]] = {}
    for e in results["episodes"]:
        name = e["name"]
        t = results["timings"].get(name, {})
        fams: dict[str, dict[str, float]] = {}
        for p in results["points"]:
            if p["episode"] != name:
                continue
            f = fams.setdefault(p["family"], {"settings": 0, "lifetimes_s": 0.0,
                                              "evaluate_s": 0.0, "uniform_s": 0.0})
            f["settings"] += 1
            f["lifetimes_s"] += p["wall"]["lifetimes_s"]
            f["evaluate_s"] += p["wall"]["evaluate_s"]
            f["uniform_s"] += p["wall"]["uniform_s"]
        out[name] = {"duration_s": e["duration_s"], "total_s": t.get("total_s"),
                     "detect_s": t.get("detect_s"), "stream_s": t.get("stream_s"),
                     "load_raw_s": t.get("load_raw_s"),
                     "online_stages": len(t.get("online_stages", {})),
                     "families": fams}
    return out


def markdown(results: Mapping[str, Any], figure: str = "curves.png") -> str:
    """The report as markdown."""
    opts = results.get("options", {})
    lines = ["# Accuracy against storage, and parameters chosen on held-out episodes", ""]
    for e in results["episodes"]:
        split = "train" if e["name"] in results["train"] else \
            "test" if e["name"] in results["test"] else "-"
        lines.append(f"- {e['name']} ({split}): {e['duration_s']:.0f} s, {e['objects']} "
                     f"objects ({e['objects_seen']} ever detected), {e['dir']}")
    if opts:
        lines.append("- queries every {every_s:g} s, sleeps every {sleep_every_s:g} s, "
                     "tolerance {tolerance_m:g} m, WM capacity {capacity}".format(**opts))
    for key, value in results.get("extra", {}).items():
        lines.append(f"- {key}: {value}")
    lines += ["", f"![curves]({figure})", ""]
    lines += _auc_lines(results) + [""]
    budget = _budget_lines(results)
    lines += budget + ([""] if budget else [])
    lines += _held_out_lines(results) + [""]
    lines += _table1_lines(results) + [""]
    lines += _curve_table(results) + [""]
    if results["skipped"]:
        lines += ["## Skipped", ""]
        for s in results["skipped"]:
            lines.append(f"- {s['key']}: {s['reason']}")
        lines.append("")
    lines += ["## Wall time", "", "| episode | length | total | detect | stream | family | "
              "settings | lifetimes s | queries s | uniform-at s |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, t in timing_summary(results).items():
        for i, (fam, f) in enumerate(t["families"].items()):
            head = (f"| {name} | {t['duration_s']:.0f} s | {_num(t['total_s'], '.1f')} s | "
                    f"{_num(t['detect_s'], '.1f')} s | {_num(t['stream_s'], '.1f')} s"
                    if i == 0 else "| | | | |")
            lines.append(f"{head} | {fam} | {f['settings']:.0f} | {f['lifetimes_s']:.1f} | "
                         f"{f['evaluate_s']:.1f} | {f['uniform_s']:.1f} |")
    return "\n".join(lines) + "\n"


def write_curves_report(results: Mapping[str, Any], out: str | Path,
                        extra: Mapping[str, Any] | None = None, *,
                        results_name: str = "results.json", markdown_name: str = "curves.md",
                        figure_name: str = "curves.png", per_episode: bool = True) -> Path:
    """Write ``results.json``, ``curves.md``, ``curves.png`` (means over the report episodes)
    and, with ``per_episode``, ``curves-<episode>.png`` into ``out``; returns the markdown's
    path."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    data = dict(results)
    if extra:
        data["extra"] = {**data.get("extra", {}), **extra}
    (folder / results_name).write_text(json.dumps(data, indent=1, allow_nan=True))
    if data["points"]:
        plot_curves(data, folder / figure_name)
        if per_episode:
            for e in data["episodes"]:
                plot_curves(data, folder / f"curves-{e['name']}.png", [e["name"]],
                            title=f"accuracy against storage on {e['name']}")
    path = folder / markdown_name
    path.write_text(markdown(data, figure_name))
    return path
