# One entry point for people and CI. Every target sets itself up: a fresh clone needs only
# python3 (>= 3.11) and make.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# The real data sets live beside the checkout (never copied in); override to point elsewhere.
export PLOT_DATA_DIR ?= $(abspath ../shared/datasets)

.PHONY: setup demo test lint bench grid delay-study clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	# torch first, pinned: the CPU wheel on this machine's disk (any other spelling may pull a
	# multi-GB CUDA build); the project's own range is then already satisfied.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

## The main job on the embedded default data set: start the server on SQLite, replay the
## synthetic loan book with PLOT and greedy over HTTP, print the regret table, write the plots.
demo: $(STAMP)
	$(PY) -m simulator replay --spawn --dataset synthetic --policy plot,greedy \
		--steps 300 --seeds 2 --out runs/demo

## The test suite (reads the real data from PLOT_DATA_DIR).
test: $(STAMP)
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

## Speed benchmarks (docs/BENCHMARKS.md).
bench: $(STAMP)
	$(PY) bench/bench_plot_step.py
	$(PY) bench/bench_service.py

## The paper's grid (docs/RESULTS.md): about an hour on 2 cores.
grid: $(STAMP)
	$(PY) -m simulator experiment --datasets adult,bank,mnist \
		--policies greedy,egreedy,neuralucb:nu=0.1,neuralucb:nu=1,neuralucb:nu=4,neuralucb:nu=10,neural_linucb:alpha=0.1,neural_linucb:alpha=1,neural_linucb:alpha=4,neural_linucb:alpha=10,plot,plot:decide_with=selected,plot:clone_steps=100 \
		--seeds 5 --steps 2000 --batch 32 --out runs/grid

clean:
	rm -rf runs .pytest_cache .ruff_cache
