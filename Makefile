# One command to set up and run the demo, one to set up and run the tests.
# Both create .venv, install the CPU build of PyTorch (pinned), then this package.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install clean wheel

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e ".[dev,all]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/rgbd-repair demo --out rgbd-repair-demo

test: $(STAMP)
	$(BIN)/python -m pytest

# the wheel, with the shipped weights, in dist/ (built from this environment's setuptools)
wheel: $(STAMP)
	$(BIN)/python -m build --wheel --no-isolation --outdir dist

clean:
	rm -rf $(VENV) rgbd-repair-demo dist build
