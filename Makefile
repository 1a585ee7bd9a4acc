# One entry point for a fresh machine: `make run` (main job) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0

.PHONY: setup run test fuzz benchmark check-dist clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e ".[train,dev]"
	touch $@

setup: $(BIN)/.installed

run: setup
	$(BIN)/kornia-fn demo
	$(BIN)/kornia-fn fit -c training/configs/synthetic.yaml

test: setup
	$(BIN)/python -m pytest

# The property tests with many random examples (the `fuzz` hypothesis profile; `make test` runs the
# derandomized `ci` profile). Failures are kept in .hypothesis/ and replayed first on the next run.
fuzz: setup
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -p no:warnings -o faulthandler_timeout=900 \
		--hypothesis-show-statistics tests/test_properties.py

# python -m build, then the wheel and the sdist each in a fresh venv (torch pinned first), `kornia-fn demo` and
# `kornia-fn fit -c NAME` run from outside the checkout (a few minutes; not part of `make test`).
check-dist: setup
	bash .ci/check_dist.sh

clean:
	rm -rf $(VENV) *.egg-info build dist
