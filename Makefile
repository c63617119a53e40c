# rkbcal: every target does its own set-up on a fresh Debian machine (as root).
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
CASE    ?= cases/smoke.toml
WORKDIR ?= work
SEED    ?= 0
PYTEST_ARGS ?=
# two pytest-xdist workers: the real engine's tests on one, the others beside them (tests/conftest.py)
PYTEST_WORKERS ?= -n 2 --dist loadgroup

.PHONY: install liggghts system-deps test lint run full-run bench clean

liggghts:
	@test -x /usr/bin/liggghts || (apt-get update && apt-get install -y liggghts)

# other system packages the tests use (each script is idempotent)
system-deps: liggghts
	@for s in scripts/install-*.sh; do if [ -e "$$s" ]; then bash "$$s" || exit 1; fi; done

$(BIN)/rkbcal: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test,render,bench,lint]'
	@touch $@

install: system-deps $(BIN)/rkbcal

test: install
	$(BIN)/pytest -q $(PYTEST_WORKERS) $(PYTEST_ARGS)

# lint, format and type checks (the same as .pre-commit-config.yaml; .ci/run runs them)
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

# the main job on the default case: one raising-cylinder run, printed
run: install
	$(BIN)/rkbcal run $(CASE) --workdir $(WORKDIR) --seed $(SEED)

# the calibration chain lab -> screen -> ascent -> ccd -> optimize -> validate, then the HTML report;
# unattended, resumes whatever finished before. `make full-run` is the smoke chain (minutes);
# `make full-run CASE=cases/rkb.toml` is the paper's (hours, see docs/report.md); LAB= skips the lab stage.
LAB              ?= cases/lab-example
JOBS             ?= $(shell nproc 2>/dev/null || echo 1)
PRESET           ?= $(if $(findstring smoke,$(notdir $(CASE))),smoke,paper)
FULL_RUN_WORKDIR ?= $(WORKDIR)/$(basename $(notdir $(CASE)))
REPEATS          ?=
STEPS            ?=
CENTER_POINTS    ?=
VALIDATE_REPEATS ?=
FULL_RUN_ARGS    ?=
FULL_RUN_OPTS     = --workdir $(FULL_RUN_WORKDIR) --preset $(PRESET) --jobs $(JOBS) $(if $(LAB),--lab $(LAB)) \
                    $(if $(REPEATS),--repeats $(REPEATS)) $(if $(STEPS),--steps $(STEPS)) \
                    $(if $(CENTER_POINTS),--center-points $(CENTER_POINTS)) \
                    $(if $(VALIDATE_REPEATS),--validate-repeats $(VALIDATE_REPEATS)) $(FULL_RUN_ARGS)
full-run: install
	$(BIN)/rkbcal full-run $(CASE) $(strip $(FULL_RUN_OPTS))

bench: install
	$(BIN)/python bench/bench_run.py
	$(BIN)/python bench/bench_optimizers.py

clean:
	rm -rf $(WORKDIR) .pytest_cache
