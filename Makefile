# Two commands are the whole set-up: `make run` and `make test`.
# The virtual environment is (re)built only when pyproject.toml changes.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench demo slow docs clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# The main job: simulate the default scenario (the seed's section 4.1), run
# dead reckoning, the smoother (online iSAM2, fixed lag, batch) and the seed's
# estimators (ABE EKF, IMM, FastSLAM) on the same log, write products and metrics.
# --force: out/run is this target's own folder; rerunning replaces the last run.
run: $(STAMP)
	$(BIN)/graphslam run --out out/run --force --method dead-reckoning,isam2,fixed-lag,batch,abe-ekf,imm,fastslam

# The seed's SSP-mismatch demonstration (section 3.3, Fig. 8).
demo: $(STAMP)
	$(BIN)/graphslam demo-mismatch --out out/demo

# Long checks kept out of `make test` (ODE reference scans, about 5 min).
slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

# The documentation site (mkdocs.yml: docs/, the CLI reference from the parser, the API
# reference from the docstrings, the notebooks with their stored outputs) into out/site,
# strictly: any warning fails. `make test` builds it too (tests/test_docs.py).
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 PYTHONDONTWRITEBYTECODE=1 $(BIN)/mkdocs build --strict

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_eigenrays.py
	$(BIN)/python benchmarks/bench_smoother.py --pings 100 --batch-sizes 300

clean:
	rm -rf $(VENV) out .pytest_cache
