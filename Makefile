# The README's quick start: `make demo` sets up and runs the main job; `make test` sets up and runs the tests.
VENV ?= .venv
PY := $(VENV)/bin/python
PYTHON ?= python3

.PHONY: setup browser demo test lint bench simulate clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[all,test]"
	touch $@

demo: setup
	$(VENV)/bin/uav-search demo

# The browser tests drive Debian's Chromium: Playwright must never download a browser of its
# own, and Debian's package is the only Chromium the registries here serve (needs root, as CI has).
browser:
	test -x /usr/bin/chromium || (apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y chromium chromium-driver)

# Two workers for everything but the browser tests, which run after them in one process:
# Playwright's session keeps an event loop running in its worker's main thread, and every
# later test there that calls asyncio.run() would fail.
# The warm-up fills numba's cache once, so that parallel workers do not each compile every
# kernel in their first service's start.
test: setup browser
	$(VENV)/bin/ruff check .
	$(VENV)/bin/uav-search warm-up
	$(VENV)/bin/pytest -n 2 --dist loadfile -m "not browser" --durations=25
	$(VENV)/bin/pytest -m browser --durations=10

lint: setup
	$(VENV)/bin/ruff check .

bench: setup
	$(VENV)/bin/uav-search bench

simulate: setup
	$(VENV)/bin/uav-search simulate

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
