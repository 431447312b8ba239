# Two entry points (see README): `make run` runs the main job, `make test` the whole suite.
# Both create the virtual environment they need in .venv on first use.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
HYPOTHESIS_PROFILE ?= ci
# three times the 2 cores CI has: the process tests spend most of their time waiting on real
# processes and sockets (3 workers kept the 2 cores 55 % busy, 4 workers 56 %); the longest files
# start first (tests/conftest.py) and idle workers steal queued tests (--dist worksteal)
PYTEST_WORKERS ?= 6

.PHONY: run test lint api bench venv clean browser fuzz soak

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/d2caf sim --report out/report.json --plot out/plot.png

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# The API reference, built from the docstrings into build/api (open build/api/index.html).
# Warnings are errors, so a name in an __all__ that does not resolve fails the test command.
API_PACKAGES := d2caf d2caf_adapters d2caf_codecs d2caf_sitl d2caf_specs
api: $(STAMP)
	$(BIN)/python -W error -m pdoc --output-directory build/api $(API_PACKAGES)

# The web page test drives Debian's chromium (Playwright cannot download its own browser here).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
		echo "installing Debian's chromium for the web page test"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; }

# the soak set (tests marked `soak`: the largest squad, full sweeps) is `make soak`; the slowest
# 20 tests are printed at the end, so that CI's log shows where the time goes
test: lint api browser
	HYPOTHESIS_PROFILE=$(HYPOTHESIS_PROFILE) $(BIN)/pytest -n $(PYTEST_WORKERS) --dist worksteal \
		-p no:cacheprovider -m "not soak" --durations=20

# Long missions and full sweeps outside CI: the tests marked `soak` (tests/conftest.py).
soak: $(STAMP)
	HYPOTHESIS_PROFILE=$(HYPOTHESIS_PROFILE) $(BIN)/pytest -n $(PYTEST_WORKERS) --dist worksteal \
		-p no:cacheprovider -m soak --durations=20

FUZZ_EXAMPLES ?= 20000
# Long fuzz runs outside CI (`make test` runs tests/fuzz briefly); failures are kept in .hypothesis.
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz HYPOTHESIS_FUZZ_EXAMPLES=$(FUZZ_EXAMPLES) $(BIN)/pytest -n $(PYTEST_WORKERS) -p no:cacheprovider tests/fuzz --hypothesis-show-statistics

bench: $(STAMP)
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache .hypothesis
