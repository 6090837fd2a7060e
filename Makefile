# dynocc: `make demo` runs the pipeline on the embedded simulated world; `make test` the tests;
# `make docs` builds the manual (mkdocs.yml, docs/) into site/.
# Both create .venv if it is missing and install the pinned dependencies into it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export PATH := $(abspath $(VENV))/bin:$(PATH)

.PHONY: install demo test params figure bench lint results docs restore

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[dev]"
	@touch $@

install: $(STAMP)

# The README's headline table comes from metrics/headline.json and holds only numbers that a
# re-run reproduces, so the README is unchanged when the metrics are.
HEADLINE := $(PY) -m dynocc.report.readme --readme README.md --headline metrics/headline.json --params params.yaml

demo: $(STAMP)
	dvc repro
	$(HEADLINE)
	@sed -n '/^<!-- headline:begin/,/^<!-- headline:end/p' README.md | sed '1d;$$d'
	@echo "(the whole report: reports/results.md; every metric: dvc metrics show)"

# The suite on PYTEST_WORKERS processes (pytest-xdist), one test file per worker at a time
# (module fixtures are built once); PYTEST_WORKERS=0 runs it in this process. The tests that
# raise SIGINT / SIGTERM in their own process run after it in this one (a signal would take
# an xdist worker down).
PYTEST_WORKERS ?= 2
SIGNAL_TESTS := tests/test_mlflow_faults.py
test: $(STAMP)
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadfile --ignore=$(SIGNAL_TESTS)
	$(PY) -m pytest -q $(SIGNAL_TESTS)

params: $(STAMP)
	$(PY) -m dynocc.config.compose --write
	$(PY) -m dynocc.metrics.dvc_plots --write

# After a failed run: params.yaml from conf/, the git-tracked outputs from the last commit,
# the cached ones with dvc checkout (src/dynocc/workspace.py).
restore: $(STAMP)
	$(PY) -m dynocc.workspace restore

figure: $(STAMP)
	$(PY) -m dynocc.viz.sweep --segment 6 --frame 55 --out docs/images/sim_sweep.png data.sim.lidar.azimuth_steps=2650

results: $(STAMP)
	$(HEADLINE)

# The manual, with --strict: a broken link, anchor or API reference fails the build.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir site

# Every benchmark, one JSON line (or block) each; compare numbers within one run only.
BENCHMARKS := $(sort $(wildcard benchmarks/*.py))
bench: $(STAMP)
	@for script in $(BENCHMARKS); do echo "== $$script"; $(PY) $$script || exit 1; done

lint: $(STAMP)
	$(PY) -m ruff check src pipelines tests benchmarks
	$(PY) -m ruff format --check src pipelines tests benchmarks
