# Two commands do all set-up on a fresh clone: `make demo` and `make test`.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench clean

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

test: $(STAMP)
	$(PY) -m pytest -q tests

bench: $(STAMP)
	$(PY) benchmarks/geometry.py --out docs/BENCHMARKS.md

clean:
	rm -rf out .pytest_cache
