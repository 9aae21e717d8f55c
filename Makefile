# geoal: two commands set everything up — `make demo` and `make test`.
# Both create (or reuse) .venv and install the pinned environment (constraints.txt).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: venv demo pendulum panda test test-slow lint bench ui server clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m geoal.cli run configs/toy-quick.yaml

pendulum: $(STAMP)
	$(PY) -m geoal.cli run configs/pendulum-quick.yaml

panda: $(STAMP)
	$(PY) -m geoal.cli run configs/panda-quick.yaml

test: $(STAMP)
	$(PY) -m pytest

test-slow: $(STAMP)
	$(PY) -m pytest -m slow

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
