# coaxjax: the two commands a fresh machine needs are `make run` and `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
RUN_STAMP := $(VENV)/.installed-run
OUT    ?= out
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.jax_cache

.PHONY: run test test-fast lint format notebooks bench paper tune clean

# `make run` needs the package alone; the tests, notebooks, benchmarks and tuning add their
# extras
$(RUN_STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e .
	touch $(RUN_STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,notebooks,bench,tune]'
	touch $(STAMP) $(RUN_STAMP)

## Set up, then run the default Monte Carlo sweep (sweeps/default.toml).
run: $(RUN_STAMP)
	$(VENV)/bin/coaxjax sweep sweeps/default.toml --out $(OUT)/default --resume
	@echo "results in $(OUT)/default (summary.md, summary.csv, results.nc, *.png)"

## Set up, lint, then run the test suite.
test: $(STAMP)
	$(VENV)/bin/ruff check coaxjax tests benchmarks
	$(VENV)/bin/ruff format --check coaxjax tests benchmarks
	$(PY) -m pytest -q -n 2 --dist worksteal --durations=15

## The fast tier: every test but those marked slow (docs/development.md).
test-fast: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist worksteal -m "not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check coaxjax tests benchmarks

format: $(STAMP)
	$(VENV)/bin/ruff format coaxjax tests benchmarks
	$(VENV)/bin/ruff check --fix coaxjax tests benchmarks

paper: $(STAMP)
	$(VENV)/bin/coaxjax paper --out $(OUT)/paper --realisations 200 --overwrite

tune: $(STAMP)
	$(VENV)/bin/coaxjax tune --controller all --out $(OUT)/tune --overwrite

bench: $(STAMP)
	$(VENV)/bin/coaxjax bench --out $(OUT)/bench --overwrite

notebooks: $(STAMP)
	$(PY) -m coaxjax.notebooks --full --html

clean:
	rm -rf $(OUT) .pytest_cache .ruff_cache
