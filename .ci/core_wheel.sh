#!/usr/bin/env bash
# The core install as a user gets it (`make core-check`, run by `make test`): build the wheel
# (`python -m build --wheel`: the C extension where a compiler is present, else the pure
# path), install it into a fresh virtual environment WITHOUT extras, and run the core
# workflow test there (tests/core/test_core_workflow.py with ROBOLETHE_CORE_ONLY=1): commit
# through a budget policy, sleep (decay + budget, no encoder), query, ledger, a small bag
# ingested and exported, `robolethe check`, and the one-line errors of the commands that
# need a missing extra. Then the same tests once more with the C extension removed (the
# install a machine without a compiler makes). Prints the venv's size and the time taken.
#
# Needs network access to PyPI (the build's setuptools, the core dependencies, pytest).
# PYTHON: the interpreter that builds and makes the venv (default: the dev venv's).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
PYTHON=${PYTHON:-$root/.venv/bin/python}
base=$("$PYTHON" -c 'import sys; print(sys.base_prefix)')
started=$(date +%s)

work=$(mktemp -d "${TMPDIR:-/tmp}/robolethe-core.XXXXXX")
trap 'rm -rf "$work"' EXIT

echo "core-check: building the wheel"
# Build isolation, as pip does for a user: setuptools comes from the build-system floor.
"$PYTHON" -m build --wheel --outdir "$work/dist" "$root" >"$work/build.log" 2>&1 || {
  cat "$work/build.log" >&2; echo "core-check: the wheel did not build" >&2; exit 1; }
wheel=$(ls "$work"/dist/robolethe-*.whl)
echo "core-check: built $(basename "$wheel")"
kernels=0
# (not `zipfile -l | grep -q`: grep stops reading at the first match, and with pipefail the
# listing's broken pipe would count as no extension)
if "$PYTHON" -c 'import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
sys.exit(0 if any(n.startswith("robolethe/filters/_kernels") for n in names) else 1)' "$wheel"
then kernels=1; fi
echo "core-check: C extension in the wheel: $([ $kernels = 1 ] && echo yes || echo 'no (pure path)')"

# A plain venv of the interpreter itself (not of the dev venv), as `python3 -m venv` makes.
"$base/bin/python3" -m venv "$work/venv"
vpy=$work/venv/bin/python
"$vpy" -m pip install -q "$wheel" 2>&1 | grep -v '^WARNING: Location' || true
"$vpy" -m pip show robolethe >/dev/null
kib=$(du -sk "$work/venv" | cut -f1)
echo "core-check: fresh venv with the core install: $((kib / 1024)) MiB, $((kib * 1024 / 1000000)) MB" \
     "on disk (du; target: at most 300 MiB, as du -h counts)"
if [ $((kib / 1024)) -ge 300 ]; then
  # Reported, not failed: the size moves with the dependencies' releases (OpenCV is most
  # of it), which a test run of this code cannot fix.
  echo "warning: the core install is over 300 MiB; its largest parts:" >&2
  du -sk "$work"/venv/lib/python3*/site-packages/* | sort -n | tail -8 >&2
fi
# The test runner goes in after the measurement; it is not part of the core.
"$vpy" -m pip install -q 'pytest>=8,<10' 2>&1 | grep -v '^WARNING: Location' || true

# The test file runs from a folder of its own, so neither the source tree nor the dev
# suite's conftest.py (hypothesis) is on the path: the installed wheel is what it tests.
mkdir "$work/tests"
cp "$root/tests/core/test_core_workflow.py" "$work/tests/"
run_tests() {
  local expect=$1; shift
  (cd "$work/tests" && env -u PYTHONPATH ROBOLETHE_CORE_ONLY=1 ROBOLETHE_EXPECT_KERNELS="$expect" \
     "$work/venv/bin/python" -m pytest -q -p no:cacheprovider --rootdir "$work/tests" \
     test_core_workflow.py "$@")
}
echo "core-check: installed in $(( $(date +%s) - started )) s; core workflow tests" \
     "(installed wheel, no extras)"
run_tests $kernels
if [ $kernels = 1 ]; then
  echo "core-check: the workflow again without the C extension (the pure path)"
  find "$work"/venv/lib/python3*/site-packages/robolethe/filters -name '_kernels*.so' -delete
  run_tests 0 -k "not extra"
fi
echo "core-check: passed in $(( $(date +%s) - started )) s"
