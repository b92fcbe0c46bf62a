# Two commands do everything on a fresh machine: `make demo` and `make test`.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(VENV)/bin/pip
EXTRAS := sim,embed,vlm,viz,plots,ros2,ray,dev
# The install is redone when what it builds changes: the project's metadata or the C passes.
BUILT := pyproject.toml setup.py doraemon_replay/_kernels.c
STAMP := $(VENV)/.installed-$(shell cat $(BUILT) | sha1sum | cut -c1-12)
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

.PHONY: demo test test-core test-clip bench lint install clean

$(STAMP): $(BUILT)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# CPU torch from this machine's disk first, so nothing pulls a CUDA build.
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[$(EXTRAS)]"
	rm -f $(VENV)/.installed-*
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/doraemon demo

test: $(STAMP)
	$(PY) -m pytest -m "not clip"

lint: $(STAMP)
	$(VENV)/bin/ruff check doraemon_replay recorders evaluators tests bench fixtures examples docs
	$(VENV)/bin/lint-imports --no-logo
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(PY) bench/run.py

# The core alone (no torch, no mujoco) in its own venv, evaluating a fixture.
test-core:
	rm -rf .venv-core
	$(PYTHON) -m venv .venv-core
	.venv-core/bin/pip install -q --upgrade pip
	.venv-core/bin/pip install -q -e .
	.venv-core/bin/python tests/core_only_check.py

# open_clip needs torchvision, which only works beside torch 2.14.1 (a CUDA build): own venv.
test-clip:
	test -x .venv-clip/bin/python || $(PYTHON) -m venv .venv-clip
	.venv-clip/bin/pip install -q --upgrade pip
	.venv-clip/bin/pip install -q -e ".[clip,dev]"
	.venv-clip/bin/python -m pytest -m clip tests/test_embedders.py

clean:
	rm -rf $(VENV) .venv-core .venv-clip demo-output build doraemon_replay/_kernels.*.so
