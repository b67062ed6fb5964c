# Two entry points: `make demo` and `make test`. Both create .venv and install the project.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-oldest-opencv lint bench peers-env peers clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e ".[all]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/fieldsense simulate --out out

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy
	$(BIN)/lint-imports

test: lint
	$(BIN)/pytest src tests

# The lowest OpenCV that pyproject allows (4.8; its wheels need numpy 1.x), in its own venv.
OLDEST := .venv-opencv48
test-oldest-opencv:
	$(PYTHON) -m venv $(OLDEST)
	$(OLDEST)/bin/pip install --quiet "opencv-python-headless==4.8.1.78" "numpy>=1.26,<2" \
		"scipy>=1.14,<1.16" "pandas<2.3" "xarray>=2024.1,<2025" "netCDF4>=1.6" \
		"tifffile>=2023.1" "matplotlib>=3.8" "pytest>=8"
	PYTHONPATH=src $(OLDEST)/bin/python -m pytest tests/test_groundtruth.py -q -p no:cacheprovider

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_core.py
	$(BIN)/python benchmarks/bench_study.py
	$(BIN)/python benchmarks/bench_horizon.py
	$(BIN)/python benchmarks/bench_scoring.py
	$(BIN)/python benchmarks/bench_scoring.py --bag
	$(BIN)/python benchmarks/bench_spectral.py
	$(BIN)/python benchmarks/bench_outdoor.py
	$(BIN)/python benchmarks/bench_scoring_rough.py
	$(BIN)/python benchmarks/bench_neighbours.py

# benchmarks/peers.py in its own venv (TensorFlow, GPflow, GPy, Pyomo): not part of `make test`.
PEERS := .venv-peers
$(PEERS)/.installed: pyproject.toml benchmarks/peers/constraints.txt
	$(PYTHON) -m venv $(PEERS)
	$(PEERS)/bin/pip install --quiet --upgrade pip
	$(PEERS)/bin/pip install --quiet -e ".[peers]" -c benchmarks/peers/constraints.txt
	$(PEERS)/bin/pip install --quiet --no-deps "GPy>=1.14.2,<1.15" "paramz==0.9.6"
	@command -v glpsol >/dev/null || echo "chama needs GLPK: apt-get install glpk-utils"
	touch $(PEERS)/.installed

peers-env: $(PEERS)/.installed

peers: peers-env
	PYTHONPATH=src $(PEERS)/bin/python benchmarks/peers.py

clean:
	rm -rf $(VENV) $(OLDEST) $(PEERS) out .pytest_cache .mypy_cache .ruff_cache
