# DTCCL — every target creates .venv on a fresh machine first.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TORCH_WHEEL_VERSION := 2.13.0

.PHONY: all setup demo demo-sim test lint typecheck format bench clean mutation known-bugs \
	compose-engine compose-test

all: setup

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first: the CPU wheel that lies on this disk (later issues use it)
	$(BIN)/pip install --quiet torch==$(TORCH_WHEEL_VERSION) numpy
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/python -m services.demo --out out/demo

demo-sim: setup
	$(BIN)/dtccl demo --out out/demo-sim

# The suite on TEST_WORKERS processes (pytest-xdist; 2 = this machine's cores, 0 = in one
# process): the tests keep their own databases, Redis keys, ports and folders.
TEST_WORKERS ?= 2

# Type-checked: the whole tree (imports of third-party packages without stubs are followed
# silently).
TYPED = dtccl dtccl_cli services edge_agent

test: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy --follow-imports=silent $(TYPED)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS)

typecheck: setup
	$(BIN)/mypy --follow-imports=silent $(TYPED)

# The import contracts of docs/ARCHITECTURE.md ([tool.importlinter] in pyproject.toml).
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

format: setup
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# Mutation testing of the rule modules, each with only its tests (docs/TESTING.md):
# `make mutation MODULES="services/gate/rules.py"`; MUTATION_SECONDS bounds each module.
MODULES ?=
MUTATION_SECONDS ?= 600
mutation: setup
	nice -n 10 $(BIN)/python tests/mutation/run.py --seconds $(MUTATION_SECONDS) $(MODULES)

# The ten one-line bugs of issue 22, each applied alone: every one must fail its tests.
known-bugs: setup
	nice -n 10 $(BIN)/python tests/mutation/known_bugs.py

# One round of the loop through the compose stack in containers (deploy/README.md): Podman
# from Debian's packages where no Docker daemon answers, images from a local Debian base.
# Throwaway secrets unless the environment gives them; COMPOSE_MINUTES bounds the round.
COMPOSE_MINUTES ?= 25
compose-engine: setup
	$(BIN)/python deploy/local/engine.py install

compose-test: setup compose-engine
	DTCCL_POSTGRES_PASSWORD=$${DTCCL_POSTGRES_PASSWORD:-$$(openssl rand -hex 16)} \
	DTCCL_REDIS_PASSWORD=$${DTCCL_REDIS_PASSWORD:-$$(openssl rand -hex 16)} \
	$(BIN)/python deploy/local/compose_round.py --max-minutes $(COMPOSE_MINUTES)

bench: setup
	$(BIN)/dtccl bench sim --json

clean:
	rm -rf $(VENV) out .pytest_cache
