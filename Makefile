# dynocc: `make demo` runs the pipeline on the embedded simulated world; `make test` the tests.
# Both create .venv if it is missing and install the pinned dependencies into it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
export PATH := $(abspath $(VENV))/bin:$(PATH)

.PHONY: install demo test params figure bench lint results clean-demo restore

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e ".[dev]"
	@touch $@

install: $(STAMP)

demo: $(STAMP)
	dvc repro
	$(PY) -m dynocc.report.readme --readme README.md --report reports/results.md
	@sed -n '/^## Occupancy prediction/,/^The paper/p' reports/results.md
	@echo "(the whole report: reports/results.md; every metric: dvc metrics show)"

test: $(STAMP)
	$(PY) -m pytest -q

params: $(STAMP)
	$(PY) -m dynocc.config.compose --write

# After a failed run: params.yaml from conf/, the git-tracked outputs from the last commit,
# the cached ones with dvc checkout (src/dynocc/workspace.py).
restore: $(STAMP)
	$(PY) -m dynocc.workspace restore

figure: $(STAMP)
	$(PY) -m dynocc.viz.sweep --segment 6 --frame 55 --out docs/images/sim_sweep.png data.sim.lidar.azimuth_steps=2650

results: $(STAMP)
	$(PY) -m dynocc.report.readme --readme README.md --report reports/results.md

# Every benchmark, one JSON line (or block) each; compare numbers within one run only.
BENCHMARKS := $(sort $(wildcard benchmarks/*.py))
bench: $(STAMP)
	@for script in $(BENCHMARKS); do echo "== $$script"; $(PY) $$script || exit 1; done

lint: $(STAMP)
	$(PY) -m ruff check src pipelines tests benchmarks
	$(PY) -m ruff format --check src pipelines tests benchmarks
