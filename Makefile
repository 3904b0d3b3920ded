# The README's two commands: `make demo` and `make test`. Both set up what is missing first.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed

.PHONY: demo test setup system-deps lint typecheck unit bench-teachers clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# torch first, pinned: a bare `torch` would pull a multi-GB CUDA build.
$(STAMP): pyproject.toml | $(PY)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e '.[dev]'
	touch $(STAMP)

system-deps:
	@command -v redis-server >/dev/null 2>&1 || { \
	  echo "installing redis-server (Debian package)"; \
	  (apt-get update -qq && apt-get install -y -qq redis-server) >/dev/null; }

setup: system-deps $(STAMP)

lint: setup
	$(VENV)/bin/ruff check telldrive services tests bench
	$(VENV)/bin/ruff format --check telldrive services tests bench

typecheck: setup
	$(VENV)/bin/mypy

unit: setup
	$(VENV)/bin/pytest -q

test: lint typecheck unit

# The main job at this stage: evaluate the rule-based expert teacher on every scenario.
demo: setup
	$(VENV)/bin/telldrive eval --policy rule --scenario all --episodes 20 --seed 0

bench-teachers: setup
	$(PY) bench/teachers.py --episodes 100 --seed 0

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
