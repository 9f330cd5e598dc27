"""The camera budget by what a frame last shows (decision 022): a preset as it is, or with keys
of its camera budget changed, on episodes, against uniform and reservoir at the same bytes.

For each episode the preset (``--preset``) goes through
:func:`robolethe.eval.evaluate.run_evaluation` (queries every ``--every`` s, a sleep every
``--sleep-every`` s), with ``--set KEY=VALUE`` replacing or adding keys of its ``Vision``
rule's ``[rule.budget]`` (``--set last_seen=false --set fill=4`` is decision 020's preset)
and ``--share`` replacing every ``bytes = "1%"`` (the budget sweep). One line per episode:
where-last-seen live and history, uniform and reservoir (the mean of the draws) in both views,
the end-of-episode answers, the bytes kept, the history's pose p95.

Run (one at a time on a shared machine)::

    nice -n 19 .venv/bin/python experiments/last_seen.py data/lifelong/t50 data/lifelong/t55 \\
        --preset tiers-budget-1pct --set last_seen=false --set fill=4

Decision 022 chose its settings on ``t50`` and ``t55`` (``robolethe simulate -d 120 -s 50``
and ``-s 55 --profile glimpses``) and reported them once on held-out episodes.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from robolethe.eval.evaluate import run_evaluation  # noqa: E402
from robolethe.eval.queries import QueryResult  # noqa: E402
from robolethe.policies import preset_text  # noqa: E402
from robolethe.policy import Policy  # noqa: E402

CAMERA = 'match = "Vision"'


def with_camera_keys(preset: str, keys: list[tuple[str, str]], share: str | None) -> Policy:
    """``preset`` with ``keys`` set in its camera rule's budget table and, with ``share``, every
    ``bytes = "1%"`` replaced by it."""
    text = preset_text(preset)
    if share is not None:
        text = text.replace('bytes = "1%"', f'bytes = "{share}"')
    if keys:
        head, found, tail = text.partition(CAMERA)
        if not found:
            raise SystemExit(f"{preset} has no rule {CAMERA}")
        rule, sep, rest = tail.partition("[[rule]]")
        for key, _ in keys:
            rule = re.sub(rf"(?m)^{re.escape(key)} = .*\n", "", rule)
        lines = "".join(f"{k} = {v}\n" for k, v in keys)
        if "[rule.budget]\n" not in rule:
            raise SystemExit(f"{preset}'s camera rule has no [rule.budget]")
        rule = rule.replace("[rule.budget]\n", "[rule.budget]\n" + lines, 1)
        text = head + found + rule + sep + rest
    name = preset + "".join(f"-{k}={v}" for k, v in keys) + (f"@{share}" if share else "")
    text = re.sub(r'(?m)^name = ".*"', f'name = "{name}"', text, count=1)
    return Policy.from_toml(text, origin=name)


def _history(r: QueryResult) -> QueryResult:
    assert r.history is not None  # run_evaluation asks both views
    return r.history


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("episodes", nargs="+", type=Path)
    ap.add_argument("--preset", default="budget-1pct")
    ap.add_argument("--set", dest="keys", action="append", default=[], metavar="KEY=VALUE",
                    help="a key of the camera rule's budget (TOML value), repeatable")
    ap.add_argument("--share", help='every "1%%" budget as this share instead, e.g. 0.25%%')
    ap.add_argument("--every", type=float, default=10.0)
    ap.add_argument("--sleep-every", type=float, default=2.0)
    args = ap.parse_args()
    keys = []
    for item in args.keys:
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise SystemExit(f"--set takes KEY=VALUE, got {item!r}")
        keys.append((key.strip(), value.strip()))
    policy = with_camera_keys(args.preset, keys, args.share)
    for ep in args.episodes:
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # budget warnings of the first sleeps
            ev = run_evaluation(ep, policy, every_s=args.every, sleep_every_s=args.sleep_every,
                                progress=False)
        r, u, res = ev.result, ev.uniform, ev.reservoirs
        res_live = sum(x.where.accuracy for x in res) / len(res)
        res_hist = sum(_history(x).where.accuracy for x in res) / len(res)
        end = r.where.per_query[-1]
        print(f"{ep.name} {policy.name}: live {100 * r.where.accuracy:.1f} history "
              f"{100 * _history(r).where.accuracy:.1f} | uniform {100 * u.where.accuracy:.1f} "
              f"reservoir {100 * res_live:.1f} / {100 * res_hist:.1f} | end {end[1]}/{end[0]} "
              f"(uniform {u.where.per_query[-1, 1]}) | bytes {100 * r.share_bytes:.2f} % | "
              f"history pose p95 {_history(r).pose.p95_m:.2f} m | "
              f"{time.perf_counter() - start:.0f} s", flush=True)


if __name__ == "__main__":
    main()
