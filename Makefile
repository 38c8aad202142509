# vla4d: the two commands a new user types are `make snapshot` (or `make render` once rendering lands) and `make test`.
# Every target that runs code sets the project up first; `make setup` is idempotent (seconds when nothing changed).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.vla4d-setup-stamp
REQS   := requirements/lock.txt requirements/sim.txt pyproject.toml scripts/setup.sh
PYTEST_ARGS ?=

.PHONY: setup sysdeps test test-fast snapshot demos tasks-manifest lint clean

setup: sysdeps $(STAMP)

sysdeps:
	@scripts/system_deps.sh

$(STAMP): $(REQS)
	scripts/setup.sh $(VENV)
	@touch $@

# The whole suite, slow simulator checks included (what CI runs).
test: setup
	$(PY) -m pytest $(PYTEST_ARGS)

# Unit tests only (no simulator): seconds.
test-fast: setup
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

# First thing to try: both views and a colour-mapped depth image of one task's init state 0.
SUITE ?= libero_spatial
TASK  ?= 0
OUT   ?= out/snapshot
snapshot: setup
	$(VENV)/bin/vla4d snapshot $(SUITE) $(TASK) --out $(OUT)

# Scripted-expert demos for all 40 tasks x 50 kept demos (resumable: a rerun keeps complete tasks).
DEMOS ?= data/demos
demos: setup
	$(VENV)/bin/vla4d demos generate --out $(DEMOS) --num 50

# Regenerate manifests/tasks.json from the installed LIBERO (checked in; a test compares them).
tasks-manifest: setup
	$(VENV)/bin/vla4d tasks --write manifests/tasks.json

lint: setup
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

clean:
	rm -rf .vla4d out .pytest_cache
