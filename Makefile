# Two entry points, both self-installing into a git-ignored .venv/ (created or reused):
#   make demo   the main job: simulate scenes, train Unisoma, MeshGraphNet, GraphSAGE, Transolver, write runs/demo/report.md
#   make test   the test suite
#   make test-slow  its slow tier (the fuzzing of own runs), which CI runs after it
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --upgrade pip "setuptools>=77" wheel ninja

# torch is installed first and pinned to the CPU wheel on disk; torch-scatter and
# torch-cluster compile against it (their build imports torch, hence
# --no-build-isolation, which also keeps a build environment from pulling a CUDA torch).
# pip's wheel cache keeps the compiled wheels, so only the first build on a machine is slow.
$(STAMP): pyproject.toml | $(PY)
	$(PIP) install "torch==2.13.0"
	$(PIP) install --no-build-isolation "torch-scatter==2.1.2" "torch-cluster==1.6.3"
	$(PIP) install --no-build-isolation -e ".[test,sim,io,fast]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m torch_unisoma demo $(DEMO_ARGS)

test: $(STAMP)
	TORCH_UNISOMA_REQUIRE_EXTENSIONS=1 $(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q --slow -m slow

clean:
	rm -rf $(VENV) build *.egg-info
