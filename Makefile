# Entry points, all self-installing into a git-ignored .venv/ (created or reused):
#   make demo        the main job: simulate scenes, train Unisoma, MeshGraphNet, GraphSAGE, Transolver, write runs/demo/report.md
#   make test        the test suite
#   make test-slow   its slow tier (the fuzzing of own runs), which CI runs after it
#   make docs        the manual (Sphinx), warnings as errors, into docs/_build/html
#   make docs-check  the built pages opened in headless Chromium: math rendered, images loaded
#   make wheel-check the sdist and wheel built, the wheel installed into a fresh venv and run there
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
DOCS_STAMP := $(VENV)/.docs-installed
WHEEL_VENV := build/wheel-venv

.PHONY: demo test test-slow install docs docs-check wheel-check clean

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
	$(PIP) install --no-build-isolation -e ".[test,sim,io,fast,rom]"
	touch $(STAMP)

$(DOCS_STAMP): pyproject.toml | $(STAMP)
	$(PIP) install --no-build-isolation -e ".[docs]"
	touch $(DOCS_STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m torch_unisoma demo $(DEMO_ARGS)

test: $(STAMP)
	TORCH_UNISOMA_REQUIRE_EXTENSIONS=1 $(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q --slow -m slow

docs: $(DOCS_STAMP)
	rm -rf docs/_build/html
	$(PY) -m sphinx -W --keep-going -q -b html docs docs/_build/html

# Debian's chromium (apt-get install chromium) renders the pages as a reader sees them
docs-check: docs
	$(PY) docs/check_pages.py docs/_build/html

# What a user's `pip install` gets: the wheel alone, in a venv that has never seen the
# source tree, run from outside it (so nothing is imported from the checkout).
wheel-check: $(STAMP)
	rm -rf dist $(WHEEL_VENV)
	$(PIP) install build
	$(PY) -m build --outdir dist .
	$(PYTHON) -m venv $(WHEEL_VENV)
	$(WHEEL_VENV)/bin/python -m pip install --upgrade pip
	$(WHEEL_VENV)/bin/python -m pip install "torch==2.13.0"
	$(WHEEL_VENV)/bin/python -m pip install dist/*.whl
	cd $(WHEEL_VENV) && bin/python -c "import torch_unisoma, sys; print('torch_unisoma', torch_unisoma.__version__, 'from', torch_unisoma.__file__); sys.exit('site-packages' not in torch_unisoma.__file__)"
	cd $(WHEEL_VENV) && bin/python -m torch_unisoma --help
	cd $(WHEEL_VENV) && bin/python $(CURDIR)/examples/pyg_drop_in.py --steps 5

clean:
	rm -rf $(VENV) build dist docs/_build docs/_generated *.egg-info
