# The two commands of the README: `make demo` and `make test`. Both install what they need.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SAMPLES := sample_data/generated
# pytest-xdist workers of make test: one per core (auto); 0: the suite in one process. A third worker on this
# 2-core machine made a fresh-clone make test slower (13:02 against 11:50, 10 % more CPU: the Chromium tests
# compete for the cores)
PYTEST_WORKERS ?= auto

.PHONY: demo test sample bench system-deps clean

system-deps:
	@bash scripts/system-deps.sh

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

# --no-compile: no bytecode for every installed file up front (half of the test install's time, torch's and
# ray's thousands of modules); Python compiles what is imported, once, on first use.
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q --no-compile -e .
	@touch $@

sample: system-deps $(VENV)/.installed
	$(BIN)/guider-viz sample --out $(SAMPLES)

demo: sample
	$(BIN)/guider-viz serve $(SAMPLES)

# The sample (a few CPU minutes) is generated in the background as soon as the package and the system packages
# are in, beside the install of the test tools (again when pyproject.toml is newer than .installed-test), the lint
# and the suite; the type check (one core, about a minute cold) runs beside the suite too. The target fails when any
# of them does (after the sample's end). The suite runs in PYTEST_WORKERS pytest-xdist workers, each test file in
# one worker (its module fixtures set up once), in the order tests/conftest.py gives: the files that do not need
# the sample first, so the workers have work while it is made; a worker that needs it before its end waits on its
# lock.
test: $(VENV)/.installed
	GUIDER_VIZ_BROWSER_TESTS=1 bash scripts/system-deps.sh
	$(BIN)/guider-viz sample --out $(SAMPLES) >$(VENV)/sample.log 2>&1 & sample=$$!; \
	{ [ $(VENV)/.installed-test -nt pyproject.toml ] || { $(BIN)/python -m pip install -q --no-compile -e ".[test]" \
	  && touch $(VENV)/.installed-test; }; } \
	  && $(BIN)/ruff check guider_viz tests benchmarks scripts setup.py \
	  && $(BIN)/ruff format --check guider_viz tests benchmarks scripts setup.py \
	  || { echo "waiting for the sample generation to end"; wait $$sample; exit 1; }; \
	$(BIN)/mypy guider_viz & mypy=$$!; \
	$(BIN)/python -m pytest -p no:cacheprovider -n $(PYTEST_WORKERS) --dist loadfile --no-loadscope-reorder \
	  --durations=20; tests=$$?; \
	wait $$sample || { tail -n 30 $(VENV)/sample.log; exit 1; }; wait $$mypy && exit $$tests

bench: system-deps $(VENV)/.installed
	for script in benchmarks/bench_*.py; do $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) $(SAMPLES) .guider_cache
