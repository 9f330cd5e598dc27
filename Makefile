# The two commands a newcomer runs: `make demo` and `make test`.
# Both create .venv on first use and install what they need.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast lint docs core-check bench clean

# setup.py builds the C extension (src/robolethe/filters/_kernels.c): a change to either rebuilds.
$(STAMP): pyproject.toml setup.py src/robolethe/filters/_kernels.c
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# CPU build of PyTorch that lies on these machines' disk; never a bare `torch`. It comes
	# first, so the encoder extra's range (torch>=2.13,<2.15) pulls nothing more.
	$(PY) -m pip install -q torch==2.13.0
	# every extra (encoder, sim, server, viewer, ros, fleet, plots) and the developers' tools
	$(PY) -m pip install -q -e '.[all,dev]'
	touch $(STAMP)

# The viewer's browser tests drive Debian's chromium (Playwright's own browser download is
# not used). As root with apt-get (a CI box) it is installed; otherwise a note says how, and
# those tests are skipped.
CHROMIUM := /usr/bin/chromium
CHROMIUM_STAMP := $(VENV)/.chromium

$(CHROMIUM_STAMP): $(STAMP)
	@if [ -x $(CHROMIUM) ]; then touch $@; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  DEBIAN_FRONTEND=noninteractive apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium && touch $@; \
	else \
	  echo "note: $(CHROMIUM) is missing, so the viewer's browser tests will be skipped;" \
	       "install it with: sudo apt-get install chromium" >&2; \
	fi

# Real camera frames that tests/test_recordings.py builds bags from: Debian's ViSP image set
# (visp-images-data). Installed the same way; without it those tests are skipped.
VISP := /usr/share/visp-images-data/ViSP-images/mbt-depth/Castle-simu
VISP_STAMP := $(VENV)/.visp

$(VISP_STAMP): $(STAMP)
	@if [ -d $(VISP) ]; then touch $@; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  DEBIAN_FRONTEND=noninteractive apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -q visp-images-data && touch $@; \
	else \
	  echo "note: visp-images-data is missing, so the recording tests will be skipped;" \
	       "install it with: sudo apt-get install visp-images-data" >&2; \
	fi

demo: $(STAMP)
	$(VENV)/bin/robolethe demo

# The suite in the developers' environment (every extra), after the core install's own check.
test: $(STAMP) $(CHROMIUM_STAMP) $(VISP_STAMP) core-check
	$(PY) -m pytest -q

# The suite without the tests marked slow (the slow marker: pyproject.toml), for a quick
# check while working; CI may do the same. `make test` still runs everything.
test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

# The core install as a user gets it: the wheel (`python -m build`) in a fresh venv without
# extras, its workflow test and the missing-extra errors there (.ci/core_wheel.sh; ~1 min).
core-check: $(STAMP)
	PYTHON=$(PY) bash .ci/core_wheel.sh

# The API reference from the docstrings (mkdocs.yml; docs/api/); --strict: a broken
# reference, link, docstring or page fails the build. Output in site/. (The variable
# silences mkdocs-material's banner about its successor.)
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet

# Rules and strictness are set in pyproject.toml ([tool.ruff], [tool.mypy]).
# mypy runs even when ruff finds something, so one run lists every finding.
lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks experiments; ruff_status=$$?; \
	$(VENV)/bin/mypy src && exit $$ruff_status

bench: $(STAMP)
	$(PY) benchmarks/run.py $(BENCH)

clean:
	rm -rf $(VENV) data reports site .pytest_cache .mypy_cache .ruff_cache
