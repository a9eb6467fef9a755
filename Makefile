# Everything a fresh machine needs: each target builds its own virtual
# environment from pyproject.toml, so `make demo` and `make test` work from a
# clean clone with nothing but Python 3.11+.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast cgal bench screenshots clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,plot,formats,dask,postgres,web,webtest,dxf,notify,registration]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/crackwatch demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q

# The same without the tests marked slow (over about 5 s each): for the edit-test loop.
test-fast: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q -m "not slow"

# The optional CGAL Delaunay backend: builds diode from source (needs a C++
# compiler and Debian's libcgal-dev; a few minutes).
cgal: $(STAMP)
	$(BIN)/pip install --quiet -e '.[cgal]'

# The dashboard's pictures in docs/screenshots, as the browser tests see the pages
# (needs Debian's chromium and chromium-driver).
screenshots: $(STAMP)
	CRACKWATCH_SCREENSHOT_DIR=docs/screenshots $(BIN)/pytest -q tests/daemon/web/test_web_browser.py

bench: $(STAMP)
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV)
