"""Which coverage ratio should the budget presets use (issue 33)? Chosen on training
episodes, then measured once on held-out ones.

For each episode and ratio ``r`` (``off``: no coverage), the preset ``budget-1pct`` with
``coverage = r`` in each of its rule budgets goes through :func:`robolethe.eval.evaluate.
run_evaluation` (queries every ``--every`` s, a sleep every ``--sleep-every`` s): where-last-
seen live (the memory as it was at each time) and history (the final memory asked about every
past time), pose-at-t p95 in the history view, beside uniform and reservoir sampling at the
same bytes (each in its own two views).

Run (one at a time on a shared machine)::

    nice -n 19 .venv/bin/python experiments/coverage_ratio.py data/lifelong/t50 \\
        --ratios off,0.05,0.1,0.25,0.5 -o reports/coverage

Writes ``OUT/coverage-EPISODE.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from robolethe import budget  # noqa: E402
from robolethe.eval.evaluate import Evaluation, run_evaluation  # noqa: E402
from robolethe.eval.queries import QueryResult  # noqa: E402
from robolethe.offline import value  # noqa: E402
from robolethe.policies import preset_text  # noqa: E402
from robolethe.policy import Policy  # noqa: E402


def with_coverage(preset: str, ratio: str) -> Policy:
    """``preset`` with ``coverage = ratio`` in every budget table (``off``: removed), and no
    ``age_decay`` of its own (the run's ``--age-decay`` holds)."""
    text = re.sub(r"(?m)^(coverage|age_decay) = .*\n", "", preset_text(preset))
    if ratio != "off":
        text = re.sub(r"(?m)^(\[(?:rule\.)?budget\]\n)", rf"\1coverage = {float(ratio)}\n", text)
    name = f"{preset}-coverage-{ratio}"
    text = re.sub(r'(?m)^name = ".*"', f'name = "{name}"', text, count=1)
    return Policy.from_toml(text, origin=name)


def _row(ev: Evaluation) -> dict[str, Any]:
    def hist(r: QueryResult) -> QueryResult:
        assert r.history is not None  # run_evaluation asks both views
        return r.history

    res = ev.reservoirs
    return {
        "share_bytes": ev.result.share_bytes,
        "live": {"policy": ev.result.where.accuracy, "uniform": ev.uniform.where.accuracy,
                 "reservoir": sum(r.where.accuracy for r in res) / len(res)},
        "history": {"policy": hist(ev.result).where.accuracy,
                    "uniform": hist(ev.uniform).where.accuracy,
                    "reservoir": sum(hist(r).where.accuracy for r in res) / len(res)},
        "history_pose_p95_m": {"policy": hist(ev.result).pose.p95_m,
                               "uniform": hist(ev.uniform).pose.p95_m},
        "end": [int(ev.result.where.per_query[-1, 1]), int(ev.result.where.per_query[-1, 0])],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("episodes", nargs="+", type=Path)
    ap.add_argument("--ratios", default="off,0.05,0.1,0.25,0.5")
    ap.add_argument("--preset", default="budget-1pct")
    ap.add_argument("--age-decay", default=str(value.AGE_DECAY),
                    help="d of the value's age weight, comma-separated (patched into "
                         "robolethe.offline.value for the run)")
    ap.add_argument("--shares", default=str(budget.COVERAGE_SHARE),
                    help="the coverage trace's share of each entity's budget, comma-separated "
                         "(patched into robolethe.budget for the run)")
    ap.add_argument("--every", type=float, default=10.0)
    ap.add_argument("--sleep-every", type=float, default=2.0)
    ap.add_argument("-o", "--out", type=Path, default=Path("reports/coverage"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for ep in args.episodes:
        rows: dict[str, Any] = {}
        runs = [(r, float(sh), float(d)) for d in args.age_decay.split(",")
                for r in args.ratios.split(",")
                for sh in (args.shares.split(",") if r != "off" else [budget.COVERAGE_SHARE])]
        for ratio, share, decay in runs:
            budget.COVERAGE_SHARE, value.AGE_DECAY = share, decay
            key = (ratio if ratio == "off" else f"{ratio}@{share:g}") + f" d={decay:g}"
            start = time.perf_counter()
            ev = run_evaluation(ep, with_coverage(args.preset, ratio), every_s=args.every,
                                sleep_every_s=args.sleep_every, progress=False)
            rows[key] = {**_row(ev), "seconds": time.perf_counter() - start}
            r = rows[key]
            print(f"{ep.name} coverage {key:>15}: bytes {100 * r['share_bytes']:.2f} %  "
                  f"live {100 * r['live']['policy']:.1f} (u {100 * r['live']['uniform']:.1f}, "
                  f"r {100 * r['live']['reservoir']:.1f})  history "
                  f"{100 * r['history']['policy']:.1f} (u {100 * r['history']['uniform']:.1f}, "
                  f"r {100 * r['history']['reservoir']:.1f})  pose p95 history "
                  f"{r['history_pose_p95_m']['policy']:.2f} m  end {r['end'][0]}/{r['end'][1]}",
                  flush=True)
        (args.out / f"coverage-{ep.name}.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
