# Two entry points: `make demo` and `make test`. Each creates .venv if missing.
# `make demo` installs what the demo needs (the base dependencies, `pip install -e .`);
# `make test` also the extras (`pip install -e ".[solvers,dev]"`). One stamp file each.
# `make docs` builds the API reference (docs/api -> docs/_build/html) with the `docs` extra;
# any Sphinx warning fails it.
#
# The interpreter that creates .venv: PYTHON=/path/to/python to choose it, else the first
# of python3.13, python3.12, python3.11, python3 that is Python >= 3.11.
PYTHON_CANDIDATES := python3.13 python3.12 python3.11 python3
ifndef PYTHON
PYTHON := $(shell for p in $(PYTHON_CANDIDATES); do \
	if command -v $$p >/dev/null 2>&1 && \
		$$p -c 'import sys; raise SystemExit(sys.version_info < (3, 11))' 2>/dev/null; then \
		echo $$p; break; fi; done)
endif
VENV := .venv
BIN := $(VENV)/bin
BASE_STAMP := $(VENV)/.installed-base
DEV_STAMP := $(VENV)/.installed-dev
DOCS_STAMP := $(VENV)/.installed-docs

.PHONY: demo test lint bench clean figures screenshot docs

$(BIN)/python:
	@if [ -z "$(PYTHON)" ]; then \
		echo "make: no Python >= 3.11 found (tried $(PYTHON_CANDIDATES)); install one, or pass PYTHON=/path/to/python3.11" >&2; \
		exit 1; fi
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "make: PYTHON=$(PYTHON) is Python %d.%d; lbmpc needs 3.11 or newer" % sys.version_info[:2])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(BASE_STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e .
	touch $(BASE_STAMP)

$(DEV_STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[solvers,dev]"
	touch $(DEV_STAMP) $(BASE_STAMP)

$(DOCS_STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	touch $(DOCS_STAMP) $(BASE_STAMP)

# --overwrite: `make demo` again replaces results/demo (a plain `lbmpc demo` refuses to).
demo: $(BASE_STAMP)
	$(BIN)/lbmpc demo --overwrite

lint: $(DEV_STAMP)
	$(BIN)/ruff check src tests benchmarks examples
	$(BIN)/mypy
	$(BIN)/lint-imports --no-cache

test: lint
	$(BIN)/python -m pytest -n 2 -q

# -E: a fresh environment, so that the warnings of unchanged modules are reported again.
docs: $(DOCS_STAMP)
	$(BIN)/sphinx-build -E -W --keep-going -b html docs/api docs/_build/html
	@echo "make docs: open docs/_build/html/index.html"

# Every benchmark (~15 min on 2 cores); regenerates the README's performance block.
bench: $(DEV_STAMP)
	$(BIN)/python benchmarks/run_all.py --out results/benchmarks --write-readme

clean:
	rm -rf $(VENV) results .pytest_cache .mypy_cache .ruff_cache docs/_build

# Screenshot of the report in headless Chromium (REPORT=... SHOT=... to choose the files);
# without Chromium it says so and does nothing.
screenshot:
	@report="$(or $(REPORT),results/report/report.html)"; \
	shot="$(or $(SHOT),$$(dirname "$$report")/report.png)"; \
	chrome=""; \
	if [ -x /usr/bin/chromium ]; then chrome=/usr/bin/chromium; \
	else chrome="$$(command -v chromium || true)"; fi; \
	if [ -z "$$chrome" ]; then \
		echo "make screenshot: Chromium is not installed (no /usr/bin/chromium, no chromium on PATH); no screenshot taken"; \
		exit 0; \
	fi; \
	if [ ! -f "$$report" ]; then \
		echo "make screenshot: $$report not found; write it first (lbmpc report) or pass REPORT=path/to/report.html" >&2; \
		exit 1; \
	fi; \
	profile="$$(mktemp -d)"; \
	"$$chrome" --headless --no-sandbox --disable-gpu --disable-background-networking \
		--disable-component-update --no-first-run --disable-sync --user-data-dir="$$profile" \
		--screenshot="$$(realpath -m "$$shot")" --window-size=1280,4000 \
		"file://$$(realpath "$$report")"; \
	status=$$?; rm -rf "$$profile"; \
	if [ $$status -ne 0 ]; then echo "make screenshot: Chromium failed (exit $$status)" >&2; exit $$status; fi; \
	echo "make screenshot: wrote $$shot"
