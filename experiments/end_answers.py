"""Why end-of-episode answers fail under a 1 % budget (issue 12, question B).

For each episode: ``budget fill=4`` at a byte cap of ``--share`` (default 1 %) of the raw
bytes, sleeping every 2 s (as ``experiment --curves`` runs it), then
:func:`robolethe.eval.end_failures.diagnose` on its end-of-episode where-last-seen answers,
and the same for uniform subsampling and reservoir sampling at its bytes per entity. Prints
the counts per category and every failure.

Run (one at a time on a shared machine; a replay takes 30-90 s on a 512 s episode)::

    nice -n 19 .venv/bin/python experiments/end_answers.py data/episodes/ep1 \\
        data/episodes/ep2 data/episodes/ep3 -o reports/endanswers

Reuses ``OUT/share_vs_cap-EPISODE-cap.npz`` (written by ``experiments/share_vs_cap.py``) when
it is there and ``--share`` is 1 %; writes ``OUT/end_answers-EPISODE-METHOD.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from robolethe.episode import load_ground_truth  # noqa: E402
from robolethe.eval import curves as C  # noqa: E402
from robolethe.eval import queries as Q  # noqa: E402
from robolethe.eval.end_failures import EndDiagnosis, diagnose, summary_lines  # noqa: E402


def cap_lifetimes(folder: Path, raw: Q.RawEpisode, share: float, fill: float, out: Path,
                  policy: str | None) -> Q.Lifetimes:
    """The cap's lifetimes: replayed, or rebuilt from share_vs_cap's saved arrays."""
    saved = out / f"share_vs_cap-{folder.name}-cap.npz"
    if policy is None and share == 0.01 and fill == 4.0 and saved.is_file():
        with np.load(saved) as z:
            ents = {}
            for eid, times in raw.times.items():
                key = "vision" if eid == raw.vision_id else "pose" if eid == raw.pose_id else None
                if key is None:  # not asked by where-last-seen; kept whole here
                    ents[eid] = Q.EntityLifetime.forever(times)
                else:
                    ents[eid] = Q.EntityLifetime(times, z[f"{key}_stored"], z[f"{key}_died"])
        nbytes = {e: round(raw.mean_nbytes(e) * int(lt.kept.sum())) for e, lt in ents.items()}
        return Q.Lifetimes("cap", {"share": share, "fill": fill}, ents, nbytes, False)
    if policy is not None:
        pol = policy
        return Q.policy_lifetimes(raw, pol, sleep_every_s=C.BUDGET_SLEEP_S)
    return Q.policy_lifetimes(raw, C.fill_policy(C.share_caps(raw, share),
                                                 min(1.0, fill * share), C.fill_rates(raw)),
                              sleep_every_s=C.BUDGET_SLEEP_S)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("episodes", nargs="+", type=Path)
    p.add_argument("--share", type=float, default=0.01, help="the cap, share of raw bytes")
    p.add_argument("--fill", type=float, default=4.0)
    p.add_argument("--policy", default=None,
                   help="diagnose this preset / TOML instead of the cap (sleeping every 2 s)")
    p.add_argument("-o", "--out", type=Path, default=Path("reports/endanswers"))
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    by_method: dict[str, list[EndDiagnosis]] = {"budget": [], "uniform": [], "reservoir": []}
    for folder in args.episodes:
        raw = Q.load_raw(folder)
        detections = Q.detect_frames(raw, C._detector_for(folder), progress=False)
        gt = load_ground_truth(folder)
        names = [str(n) for n in gt["object_names"]]
        if not np.array_equal(gt["frame_times_ns"], raw.times[raw.vision_id]):
            raise SystemExit(f"error: {folder}: ground-truth frames are not the raw frames")
        life = cap_lifetimes(folder, raw, args.share, args.fill, args.out, args.policy)
        shares = {e: min(1.0, int(lt.kept.sum()) / lt.times.size)
                  for e, lt in life.entities.items()}
        methods = {"budget": life, "uniform": Q.uniform_lifetimes(raw, shares),
                   "reservoir": Q.reservoir_lifetimes(raw, shares, seed=0)}
        for name, lt in methods.items():
            d = diagnose(lt, raw, detections, gt["visible_pixels"], names, episode=folder.name)
            by_method[name].append(d)
            (args.out / f"end_answers-{folder.name}-{name}.json").write_text(
                json.dumps(d.to_json(), indent=1))
            if name == "budget":
                print(f"\n{folder.name} {name}: {d.correct}/{d.asked} correct at the end")
                for f in d.failures:
                    run = "-" if f.run_s is None else f"{f.run_s[0]:.2f}-{f.run_s[1]:.2f} s"
                    print(f"  {f.obj:16s} {f.category:20s} ref {f.reference_s:7.2f} s  answer "
                          f"{'-' if f.answer_s is None else f'{f.answer_s:7.2f} s'}  run {run} "
                          f"({f.run_frames} fr, stored {f.stored}, kept {f.kept}, evicted "
                          f"showing {f.evicted_showing}, of them near {f.evicted_correct})  err "
                          f"{'-' if f.error_m is None else f'{f.error_m:.2f} m'}", flush=True)
    for name, ds in by_method.items():
        print(f"\n{name} (same bytes per entity as the budget):")
        print("\n".join(summary_lines(ds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
