# Two commands: `make demo` and `make test`. Both create/refresh .venv first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test clean system-deps

# Debian's libllvm19 for Mitsuba's llvm_ad_rgb variant (installed if missing and we may).
system-deps:
	@bash harness/system_deps.sh

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

demo: system-deps $(STAMP)
	$(BIN)/python -m harness render cornell-box --estimator nee --progressive --passes 8 --photons 1M --spp 1 --out out/demo.exr

# lint-imports: the layering of pyproject.toml's [tool.importlinter] (README, "Architecture")
# The suite in parallel (pytest-xdist) on up to 4 cores: TEST_WORKERS=1 runs it serially.
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 2); [ $$n -gt 4 ] && n=4; echo $$n)

test: system-deps $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

clean:
	rm -rf $(VENV) out .pytest_cache
