"""Run every benchmark (``make bench``), or the ones named: ``run.py core sim startup``."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str]) -> None:
    benches = sorted(HERE.glob("bench_*.py"))
    if argv:
        wanted = set(argv)
        benches = [b for b in benches if b.stem.removeprefix("bench_") in wanted]
        if len(benches) != len(wanted):
            known = ", ".join(b.stem.removeprefix("bench_")
                              for b in sorted(HERE.glob("bench_*.py")))
            sys.exit(f"unknown benchmark in {sorted(wanted)}; known: {known}")
    for bench in benches:
        print(f"\n===== {bench.stem} =====", flush=True)
        # Each benchmark runs with its defaults: the names given here are not its arguments.
        sys.argv = [str(bench)]
        runpy.run_path(str(bench), run_name="__main__")


if __name__ == "__main__":
    main(sys.argv[1:])
