# One entry point for a fresh machine: `make run` (main job) and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
TORCH := torch==2.13.0

.PHONY: setup run test test-slow test-all fuzz benchmark check-dist clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q $(TORCH)
	$(BIN)/pip install -q -e ".[train,dev]"
	touch $@

setup: $(BIN)/.installed

# The shipped weights beside RANSAC on fresh synthetic pairs (printed), then a short fit (training/configs/quick.yaml:
# its validation metrics printed, its checkpoints and metrics.csv under runs/quick/); a few minutes on 2 cores.
run: setup
	$(BIN)/kornia-fn demo
	$(BIN)/kornia-fn fit -c training/configs/quick.yaml
	@echo "make run: the demo's results are above; the fit's checkpoints and metrics.csv are under runs/quick/lightning_logs/ (longer: kornia-fn fit -c synthetic)"

# `make test`: every test but those marked slow (minutes each: Inductor's compile, ONNX on the shipped weights, the
# temple's full reconstruction): 7 min 53 s for 1155 tests in a fresh clone's `.ci/run` on the 2-core machine,
# nothing else running (2026-12-24, evening; earlier that day 5 min 20 s for 1088, at most 3.2 GB resident,
# /usr/bin/time -v); `make test-slow` runs those alone (100 s in the same run).
test: setup
	$(BIN)/python -m pytest -m "not slow"

test-slow: setup
	$(BIN)/python -m pytest -m slow

test-all: test test-slow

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
