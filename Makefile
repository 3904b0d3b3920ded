# The README's two commands: `make demo` and `make test`. Both set up what is missing first.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed

.PHONY: demo test setup system-deps lint typecheck unit clean \
	bench-teachers bench-env bench-memory bench-teacher bench-train bench-learning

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

bench-env: setup
	$(PY) bench/env_throughput.py --steps 240 --rounds 4 --async-steps 120 --profile --profile-steps 40 --output bench/results/env-throughput.md

bench-memory: setup
	$(PY) bench/memory_search.py --sizes 1000,10000,100000

bench-teacher: setup
	$(PY) bench/teacher_throughput.py --seconds 5 --workers 2

bench-train: setup
	$(PY) bench/train_throughput.py --scenario intersection --steps 3200 --num-envs 2

bench-learning: setup
	$(PY) bench/learning.py --scenarios intersection,merge --steps 30000 --seeds 0,1,2

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
