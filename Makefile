# Two commands do all set-up on a fresh clone: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast docs bench nets paper clean

# `make test` runs the whole suite on two pytest-xdist workers, one per core, a test file at a time
# (module fixtures are built once); the longest files (by a cold run's durations) start first, so
# that no long file starts last.
FIRST := tests/test_engine.py tests/test_gradients.py tests/test_devices.py tests/test_build.py \
         tests/test_scenarios.py tests/test_scenario_triaxial.py tests/test_pair_nets.py \
         tests/test_notebooks.py tests/test_scenario_sweep.py tests/test_readme.py \
         tests/test_incremental.py tests/test_nets.py tests/test_potential.py \
         tests/test_quadrature.py tests/test_fidelity.py tests/test_settled.py \
         tests/test_stability.py tests/test_convex.py
TESTS := $(FIRST) $(filter-out $(FIRST),$(sort $(wildcard tests/test_*.py)))

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) training/generate_dataset.py --shape sand --n-vertices 400 --kind pp \
	    --samples 20000 --seed 0 --out out/demo/sand_pp --plot out/demo/sand_pp.png
	$(PY) training/generate_dataset.py --shape sand --n-vertices 400 --kind pb \
	    --samples 10000 --seed 0 --out out/demo/sand_pb --plot out/demo/sand_pb.png
	$(VENV)/bin/jaxdem evaluate --nets sand --data out/demo/sand_pp out/demo/sand_pb \
	    --plots out/demo/nets_sand
	$(VENV)/bin/jaxdem run packing --backend neural --preset quick --out out/demo/packing
	@echo ""
	@echo "make demo made, under out/demo/:"
	@echo "  sand_pp.png, sand_pb.png    what the paper's sampler drew (datasets sand_pp/, sand_pb/)"
	@echo "  nets_sand/pp.png, pb.png    the shipped sand nets against exact geometry on those poses"
	@echo "  packing/packing.png         200 grains settling: heights, speeds, unbalanced force"
	@echo "  packing/metrics.json        porosity, contacts, Cundall number of that run"
	@echo "  packing/vtk/series.pvd      the grains over time: open it in ParaView"
	@echo "next: README.md (quickstart), notebooks/, make docs (API reference)"

test: $(STAMP)
	$(PY) -m pytest -q -n 2 --dist loadfile --durations=60 $(TESTS)

# The inner loop: every test but those marked slow, under 5 minutes on 2 cores; CI runs `make test`.
test-fast: $(STAMP)
	$(PY) -m pytest -q --durations=15 -m "not slow" tests

# The API reference, built from the docstrings by pdoc, a page per module: out/api/index.html.
API_OUT ?= out/api
API_MODULES = $(subst /,.,$(basename $(sort $(shell find jaxdem scenarios -name '*.py' ! -name '__init__.py'))))
docs: $(STAMP)
	$(PY) -m pdoc --docformat markdown -o $(API_OUT) jaxdem scenarios $(API_MODULES)
	@echo "API reference: $(API_OUT)/index.html"

bench: $(STAMP)
	$(PY) benchmarks/geometry.py --out docs/BENCHMARKS.md
	$(PY) benchmarks/nets_pretrained.py --out docs/BENCHMARKS.md
	$(PY) benchmarks/nets_tradeoff.py --train data/sand400_pp_s1 --test data/sand400_pp_t1001 \
	    --retime 3 --out docs/BENCHMARKS.md
	$(PY) benchmarks/cundall.py --out docs/BENCHMARKS.md
	$(PY) benchmarks/stability.py --out docs/STABILITY.md

# The shipped nets, from scratch (datasets, guide nets, training, evaluation): hours on 2 cores.
nets: $(STAMP)
	$(PY) training/pretrained.py sphere sand bolt sand-fast

# The paper-size experiments (docs/REPRODUCTION.md), neural backend with the fast nets: about
# 12 hours on 2 cores. Each run resumes after its last checkpoint and a finished one only
# rewrites its outputs, so after an interruption run `make paper` again.
PAPER ?= out/paper
JAXDEM := $(VENV)/bin/jaxdem
paper: $(STAMP)
	$(JAXDEM) run packing --backend neural --preset paper --nets sand-fast --out $(PAPER)/packing
	$(JAXDEM) run column_collapse --backend neural --preset paper --nets sand-fast \
	    --set packing=$(PAPER)/packing --out $(PAPER)/collapse
	$(JAXDEM) run triaxial --backend neural --preset paper --nets sand-fast --density dense \
	    --set speed=0.05 --set gain=4e-6 --out $(PAPER)/tx_dense_v05
	$(JAXDEM) run triaxial --backend neural --preset paper --nets sand-fast --density loose \
	    --set speed=0.05 --set gain=4e-6 --out $(PAPER)/tx_loose_v05
	$(JAXDEM) compare $(PAPER)/tx_dense_v05 $(PAPER)/tx_loose_v05 --out $(PAPER)/tx_compare
	$(JAXDEM) run vertex_sweep --backend both --preset paper --out $(PAPER)/sweep

clean:
	rm -rf out .pytest_cache
