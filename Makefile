# Two commands set everything up on a fresh machine: `make demo` and `make test`.
# torch is installed first and pinned: its CPU wheel lies on local disk, and an
# unpinned torch makes pip fetch a multi-GB CUDA build.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
TORCH  := torch==2.13.0
STAMP  := $(VENV)/.installed

.PHONY: install demo test bench clean

install: $(STAMP)

$(STAMP): setup.cfg pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip
	$(PIP) install $(TORCH)
	$(PIP) install -e ".[dev]"
	touch $(STAMP)

# The main job, small: the committed SFT checkpoint, a short TEMPO post-training, SFT vs TEMPO on 100 chains.
demo: $(STAMP)
	$(PY) demo.py

test: $(STAMP)
	$(PY) -m pytest -n 2 tests

bench: $(STAMP)
	$(PY) benchmarks/env_speed.py
	$(PY) benchmarks/update_cost.py
	$(PY) benchmarks/sft_step.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
