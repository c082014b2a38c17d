# The two commands of the README: `make demo` and `make test`. Both install what they need.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
SAMPLES := sample_data/generated
# pytest-xdist workers of make test (auto: one per core; 0: the suite in one process)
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

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q --no-compile -e ".[test]"
	@touch $@ $(VENV)/.installed

sample: system-deps $(VENV)/.installed
	$(BIN)/guider-viz sample --out $(SAMPLES)

demo: sample
	$(BIN)/guider-viz serve $(SAMPLES)

# The type check (one core, about a minute cold) runs beside the suite, which often waits on browsers and servers;
# the target fails when either does. The suite runs in one pytest-xdist worker per core, each test file in one
# worker (its module fixtures set up once; PYTEST_WORKERS=0 runs it in one process); the first worker to need the
# sample generates it, the others wait.
test: $(VENV)/.installed-test
	GUIDER_VIZ_BROWSER_TESTS=1 bash scripts/system-deps.sh
	$(BIN)/ruff check guider_viz tests benchmarks scripts setup.py
	$(BIN)/ruff format --check guider_viz tests benchmarks scripts setup.py
	$(BIN)/mypy guider_viz & mypy=$$!; $(BIN)/python -m pytest -p no:cacheprovider -n $(PYTEST_WORKERS) --dist loadfile --durations=20; tests=$$?; wait $$mypy && exit $$tests

bench: system-deps $(VENV)/.installed
	for script in benchmarks/bench_*.py; do $(BIN)/python $$script || exit 1; done

clean:
	rm -rf $(VENV) $(SAMPLES) .guider_cache
