# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Every venv is installed from its committed lock (requirements/*.lock, see requirements/README.md).
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
EXTRAS := sim,embed,vlm,viz,plots,ros2,ray,dev
LOCK := requirements/dev.lock
# The CPU build of torch: from a local folder of wheels where there is one (this machine's
# /opt/wheels), else from PyTorch's CPU index. Both `make` installs and `make lock` use it.
TORCH_WHEELS ?= /opt/wheels
TORCH_SOURCE := $(if $(wildcard $(TORCH_WHEELS)/torch-*.whl),--find-links $(TORCH_WHEELS),--extra-index-url https://download.pytorch.org/whl/cpu)
# The install is redone when what it builds changes: the lock, the project's metadata or the C passes.
BUILT := $(LOCK) pyproject.toml setup.py $(sort $(shell find doraemon_replay -name '*.c' -o -name '*.h'))
STAMP := $(VENV)/.installed-$(shell cat $(BUILT) | sha1sum | cut -c1-12)
export MUJOCO_GL ?= egl
export HF_HUB_OFFLINE := 1
export TRANSFORMERS_OFFLINE := 1

# $(call from_lock,VENV,LOCK): the lock's exact files (hash-checked, nothing resolved), then the
# project itself, built by the lock's setuptools.
define from_lock
	test -x $(1)/bin/python || $(PYTHON) -m venv $(1)
	$(1)/bin/python -m pip install -q --require-hashes --no-deps $(TORCH_SOURCE) -r $(2)
	$(1)/bin/python -m pip install -q --no-deps --no-build-isolation -e .
	$(1)/bin/python -m pip check
endef

.PHONY: demo test test-latest test-sanitize test-core test-clip bench lint docs install lock clean

$(STAMP): $(BUILT)
	$(call from_lock,$(VENV),$(LOCK))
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
	$(VENV)/bin/mypy doraemon_replay/__init__.py  # the package's .py (the run above reads its stub)

bench: $(STAMP)
	$(PY) bench/run.py

# The documentation site, into site/; its reference pages are generated from the code by the
# hook docs/hooks/reference.py at every build, and --strict fails on any broken link.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --quiet

# The newest releases that pyproject.toml's ranges allow, in a venv of their own, under the same
# tests: an upstream release that breaks us shows here first. Not part of .ci/run.
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install -q --upgrade pip
	.venv-latest/bin/python -m pip install -q $(TORCH_SOURCE) torch==2.13.0
	.venv-latest/bin/python -m pip install -q --upgrade --upgrade-strategy eager -e ".[$(EXTRAS)]"
	.venv-latest/bin/python -m pip list --format freeze | grep -i -E '^(rerun-sdk|ray|mujoco|numpy|torch)=='
	.venv-latest/bin/python -m pytest -m "not clip"

# The compiled kernels under AddressSanitizer and UndefinedBehaviorSanitizer: a copy of the
# working tree in build/sanitize, its extension built with DORAEMON_SANITIZE=1 (setup.py: every
# UB check aborts), then the kernel tests (each run compiled and numpy) and the fuzz tests,
# with the sanitizer runtimes preloaded into the venv's Python (not built with them). Leak
# checks are off: CPython's own allocations at exit are not ours.
SANITIZE_TESTS := tests/test_proposer_kernels.py tests/test_fast_kernels.py tests/test_fixedmath.py \
	tests/test_writer_fast_paths.py tests/test_agent_exact.py tests/test_fuzz_logs.py \
	$(wildcard tests/test_fuzz_ros2.py)
test-sanitize: $(STAMP)
	rm -rf build/sanitize && mkdir -p build/sanitize
	git ls-files -z --cached --others --exclude-standard | xargs -0 cp --parents -t build/sanitize
	cd build/sanitize && DORAEMON_SANITIZE=1 ../../$(PY) setup.py -q build_ext --inplace
	cd build/sanitize && LD_PRELOAD="$$(gcc -print-file-name=libasan.so) $$(gcc -print-file-name=libubsan.so)" \
	  ASAN_OPTIONS=detect_leaks=0:abort_on_error=1:strict_string_checks=1 \
	  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 PYTHONPATH=$$PWD \
	  ../../$(PY) -m pytest -p no:cacheprovider -q $(SANITIZE_TESTS)

# Re-resolve every lock to the newest releases the ranges allow (uv, pinned here).
UV_VERSION := 0.13.15
UV := .venv-lock/bin/uv
UV_COMPILE := $(UV) pip compile --quiet --upgrade --generate-hashes --python-version 3.11 \
	--python-platform x86_64-manylinux_2_28 --custom-compile-command "make lock"
lock:
	test -x $(UV) || ($(PYTHON) -m venv .venv-lock && .venv-lock/bin/pip install -q uv==$(UV_VERSION))
	$(UV_COMPILE) $(TORCH_SOURCE) pyproject.toml requirements/build.in \
	  $(foreach e,$(subst $(comma), ,$(EXTRAS)),--extra $(e)) -o requirements/dev.lock
	$(UV_COMPILE) pyproject.toml requirements/build.in -o requirements/core.lock
	$(UV_COMPILE) pyproject.toml requirements/build.in --extra clip --extra dev -o requirements/clip.lock
comma := ,

# The core alone (no torch, no mujoco) in its own venv, evaluating a fixture.
test-core:
	rm -rf .venv-core
	$(call from_lock,.venv-core,requirements/core.lock)
	.venv-core/bin/python tests/core_only_check.py

# open_clip needs torchvision, which only works beside torch 2.14.1 (a CUDA build): own venv.
test-clip:
	$(call from_lock,.venv-clip,requirements/clip.lock)
	.venv-clip/bin/python -m pytest -m clip tests/test_embedders.py

clean:
	rm -rf $(VENV) .venv-core .venv-clip .venv-latest .venv-lock demo-output build site doraemon_replay/_kernels.*.so
