# Two commands do all the set-up on a fresh machine (Python 3.11, pip, gcc, make):
#   make demo   creates .venv, installs moedp, runs the main job
#   make test   creates .venv, installs moedp with test extras, runs ruff and the test suite
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all,dev]'
	touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(VENV)/bin/moedp demo --overwrite

# one test file per core (--dist loadfile: a file's module fixtures are built once)
test: $(STAMP)
	$(PY) -m ruff check .
	MUJOCO_GL=egl $(PY) -m pytest -q -n auto --dist loadfile

test-fast: $(STAMP)
	$(PY) -m ruff check .
	MUJOCO_GL=egl $(PY) -m pytest -q -n auto --dist loadfile -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_policy.py

clean:
	rm -rf $(VENV) build src/*.egg-info
