# The Makefile calls only the CLI (and pip/pytest). Two commands matter:
#   make all    set up .venv, install, run the whole pipeline on the built-in robot
#   make test   set up .venv if needed, run the developer tier of the tests (-m "not slow", every core)
# `make test-all` runs that tier and then the slow one (what .ci/run runs, then `make docs`).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: all setup test test-slow test-all bench studies regenerate reference docs hardening fuzz arm-qemu clean

all: $(STAMP)
	$(BIN)/omr-codegen all

setup: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

# pytest-xdist on every core; each test file stays on one worker (--dist loadfile), so a
# file's module fixtures (built FMUs, generated trees) are made once.
PYTEST := $(BIN)/python -m pytest -q -n auto --dist loadfile

test: $(STAMP)
	$(PYTEST) -m "not slow"

test-slow: $(STAMP)
	$(PYTEST) -m slow

test-all: test test-slow

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_derive_verify.py
	$(BIN)/python benchmarks/bench_controller_step.py
	$(BIN)/python benchmarks/bench_plant_rtf.py
	$(BIN)/python benchmarks/bench_report.py
	$(BIN)/python benchmarks/bench_arm.py
	$(BIN)/python benchmarks/bench_study.py
	$(BIN)/python benchmarks/bench_publish.py
	$(BIN)/python benchmarks/bench_identify.py

# The paper-question studies (1024 samples each: many minutes on 2 cores; not part of
# `all` or `test`), then the report with both embedded. --resume runs a study afresh,
# completes an interrupted one, and only republishes a finished one; a study there of
# another study file or omr-codegen version is refused (remove it or pass --force).
studies: $(STAMP)
	$(BIN)/omr-codegen study paper_circle --out study/paper_circle --resume
	$(BIN)/omr-codegen study paper_lemniscate --out study/paper_lemniscate --resume
	$(BIN)/omr-codegen report --study study/paper_circle --study study/paper_lemniscate

# Sanitizers, fuzzing, leak checks, static analysis, property tests, interruption
# (also part of `make test`; this runs them alone and prints their figures).
hardening: $(STAMP)
	$(BIN)/python -m pytest -q tests/test_hardening.py tests/test_properties.py tests/test_interrupt.py
	$(BIN)/python tests/hardening_summary.py

# The bare-metal SysTick firmware (single precision) of the paper robot and every example
# robot on QEMU's netduinoplus2 board, against the x86 build (also part of `make test`
# where qemu-system-arm is installed; skipped with the reason otherwise).
arm-qemu: $(STAMP)
	$(BIN)/python -m pytest -q -rs tests/test_arm.py -k emulated_board

# The same fuzzers with long budgets.
fuzz: $(STAMP)
	OMR_FUZZ_SECONDS=600 OMR_FUZZ_RUNS=5000000 OMR_FMI_SEQUENCES=3000 \
		$(BIN)/python -m pytest -q tests/test_hardening.py -k "fuzz or random"
	$(BIN)/python tests/hardening_summary.py

# Rewrite generated/ (the built-in robot) and examples/ (the built-in example robots): the golden test's fix.
# The C API page is generated from generated/'s headers, so the reference pages follow.
regenerate: $(STAMP)
	$(BIN)/omr-codegen generate
	$(BIN)/omr-codegen generate --robot src/omr_codegen/data/examples/ssl.toml --out examples/ssl
	$(BIN)/omr-codegen generate --robot src/omr_codegen/data/examples/mecanum.toml --out examples/mecanum
	$(BIN)/python docs/gen_reference.py

# Rewrite the generated reference pages (docs/reference/) and the shipped JSON Schemas
# (src/omr_codegen/data/schemas/) from the code: tests/test_docs.py's and test_schema.py's fix.
reference: $(STAMP)
	$(BIN)/python docs/gen_reference.py

# The docs site, into site/: MkDocs with Material (the docs extra, installed here), offline.
# The reference pages must match the code (--check writes nothing), and --strict fails the
# build on any warning: a broken internal link or anchor, a page missing from the nav. Not with
# --quiet: MkDocs 1.6 does not count the warnings --quiet hides, and --strict then passes.
DOCS_STAMP := $(VENV)/.docs-stamp

$(DOCS_STAMP): pyproject.toml $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[test,docs]"
	touch $@

docs: $(DOCS_STAMP)
	$(BIN)/python docs/gen_reference.py --check
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

clean:
	rm -rf $(VENV) build .pytest_cache site
