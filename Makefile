# geoal: two commands set everything up — `make demo` and `make test`.
# Both create (or reuse) .venv and install the pinned environment (constraints.txt).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: venv demo pendulum panda test test-slow lint bench ui server clean

# The install: uv (from PyPI, pinned) resolves and installs the same pinned set as pip would,
# in a fraction of the time (docs/speed.md); pip is the fallback when uv cannot (an index
# only pip is configured for). uv does not read pip's configuration: PIP_FIND_LINKS (where a
# local torch wheel lies) is passed on. The installed code is compiled to .pyc afterwards, as
# pip does: without them every process compiles torch, MLflow and Prefect anew where
# PYTHONDONTWRITEBYTECODE is set. compileall rather than uv's --compile-bytecode, whose worker
# failed on a fresh clone here ("Bytecode compilation failed, expected …/sympy/…, received ''"),
# and a file that does not compile (a package's own test data) does not fail the install, as
# with pip.
UV_VERSION := 0.13.15
FIND_LINKS := $(if $(PIP_FIND_LINKS),--find-links $(PIP_FIND_LINKS))

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip uv==$(UV_VERSION)
	$(VENV)/bin/uv pip install --quiet --python $(PY) $(FIND_LINKS) -c constraints.txt -e '.[dev]' \
	  || $(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	$(PY) -m compileall -q -j 0 $(VENV)/lib >/dev/null || true
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m geoal.cli run configs/toy-quick.yaml

pendulum: $(STAMP)
	$(PY) -m geoal.cli run configs/pendulum-quick.yaml

panda: $(STAMP)
	$(PY) -m geoal.cli run configs/panda-quick.yaml

# Both suites on 2 pytest-xdist workers. The default suite sends one test file to a worker at a
# time (its module fixtures run once); the slow suite sends single tests (each fault test runs
# its own commands), tests of one xdist_group to one worker.
TEST_WORKERS ?= 2

test: $(STAMP)
	$(PY) -m pytest -n $(TEST_WORKERS) --dist loadfile

test-slow: $(STAMP)
	$(PY) -m pytest -m slow -n $(TEST_WORKERS) --dist loadgroup

lint: $(STAMP)
	$(VENV)/bin/ruff check geoal flows tests benchmarks

bench: $(STAMP)
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev,bench]'
	$(PY) benchmarks/bench_mf_grid.py
	$(PY) benchmarks/bench_geodesic.py
	$(PY) benchmarks/bench_pendulum_render.py
	$(PY) benchmarks/bench_runners.py
	$(PY) benchmarks/bench_pool_flow.py
	$(PY) benchmarks/bench_decision.py

ui: $(STAMP)
	$(PY) -m geoal.cli ui

server: $(STAMP)
	$(PY) -m geoal.cli server

clean:
	rm -rf $(VENV) outputs .pytest_cache
