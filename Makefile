# facetrack: every task behind a make target (README.md).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
STAMP  := $(VENV)/.installed
# Torch first and pinned: on this machine 2.13.0 is a CPU build on disk; left to
# itself pip would pull a multi-GB CUDA build to satisfy kornia.
TORCH  := torch==2.13.0
# `make test`: pytest-xdist workers, each test file on one of them (its module fixtures
# built once) in the order collected (tests/conftest.py puts the longest first), and
# OpenMP/BLAS threads per worker: together the two cores, no more (idle BLAS threads spin
# on the core the other worker needs). Bytecode is cached even where the environment says
# not to (PYTHONDONTWRITEBYTECODE): every worker, and every process a test starts (segment
# and Dask workers, synth's FEM process), would compile the package and the test modules
# again.
TEST_WORKERS ?= 2
THREADS ?= 1

.PHONY: setup test lint bench bench-peers peers-venv demo clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --disable-pip-version-check $(TORCH)
	$(PIP) install -q --disable-pip-version-check -e '.[dev]'
	touch $(STAMP)

test: setup
	env -u PYTHONDONTWRITEBYTECODE OMP_NUM_THREADS=$(THREADS) \
		$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile --no-loadscope-reorder

lint: setup
	$(VENV)/bin/ruff check facetrack_cli tests benchmarks
	$(VENV)/bin/mypy

# MediaPipe, the peer of bench_peers/bench_real, in a venv of its own: it pins numpy < 2 and
# its own OpenCV, so it never enters facetrack's dependencies. Its face models ship in the wheel.
PEERS_VENV := benchmarks/.peers-venv
PEERS_STAMP := $(PEERS_VENV)/.installed
MEDIAPIPE := mediapipe==0.10.21

peers-venv: $(PEERS_STAMP)

$(PEERS_STAMP):
	test -x $(PEERS_VENV)/bin/python || $(PYTHON) -m venv $(PEERS_VENV)
	$(PEERS_VENV)/bin/python -m pip install -q --disable-pip-version-check $(MEDIAPIPE)
	touch $(PEERS_STAMP)

bench-peers: setup peers-venv
	$(PY) benchmarks/bench_peers.py
	$(PY) benchmarks/bench_real.py

bench: setup peers-venv
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done
	$(PY) benchmarks/summary.py

demo: setup
	$(PY) -m facetrack_cli.demo

clean:
	rm -rf $(VENV) $(PEERS_VENV) .pytest_cache .mypy_cache .ruff_cache
