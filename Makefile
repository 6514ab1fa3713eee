# The study's commands. Each target does its own set-up (scripts/setup.sh, idempotent).
#   make figures   regenerate every figure and table (all notebooks, full mode) -> figures/
#   make test      unit tests + every notebook in quick mode -> build/executed, build/figures
#   make unit      the unit tests alone: no notebook, no training, no browser (a few minutes)
#   make quick     every notebook in quick mode, for a fast look -> build/figures
#   make site      the study as static HTML from the executed notebooks -> build/site/index.html
SHELL := /bin/bash
PY := .venv/bin/python

# A local mirror of the real data files (used before any download); ../shared/data/real here.
export STUDYUTILS_DATA_MIRROR ?= $(abspath $(wildcard ../shared/data/real))
export PYVISTA_OFF_SCREEN := true
export VTK_DEFAULT_OPENGL_WINDOW := vtkEGLRenderWindow
export MPLBACKEND ?= Agg
export OMP_NUM_THREADS ?= 1
# notebooks run at once by `make figures` / `make quick` (one process and one thread each)
JOBS ?= 2

.PHONY: setup test unit figures quick site lock clean
setup:
	@scripts/setup.sh

test:
	@scripts/setup.sh --browser
	@echo "make test: unit tests and every notebook in quick mode (executed notebooks in build/executed)"
	$(PY) -m pytest tests -v --durations=15

unit: setup
	$(PY) -m pytest tests -m "not notebook and not slow" -q --durations=10

figures: setup
	@if [ -z "$(ALLOW_DIRTY)" ] && [ -n "$$(git status --porcelain -- . ':(exclude)figures' 2>/dev/null)" ]; then \
	  echo "make figures: the tree has uncommitted changes; commit them so every figure names its commit" \
	       "(or run ALLOW_DIRTY=1 make figures)"; exit 2; fi
	@echo "make figures: every notebook in full mode, figures and numbers to figures/"
	$(PY) -m studyutils notebooks --jobs $(JOBS)
	$(PY) -m studyutils claims

quick: setup
	$(PY) -m studyutils notebooks --quick --jobs $(JOBS)

site: setup
	$(PY) -m studyutils site

lock: setup
	$(PY) -m pip freeze --exclude-editable | sed 's/^torch==.*/torch==2.13.0/' > requirements.lock

clean:
	rm -rf build
