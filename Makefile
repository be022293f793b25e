# rolnn: run `make help` for the targets. Every target sets up .venv on first use.
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
QUICK ?=
NB_FLAGS := $(if $(QUICK),,--full)
CLAIM_FLAGS := $(if $(QUICK),--quick,)

.DEFAULT_GOAL := help

help: ## show this help
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-12s %s\n", $$1, $$2}'
	@echo "  notebooks/book run at paper scale from the committed models (6 min on a fresh clone, 3 min after);"
	@echo "  QUICK=1: small settings (CI, ~70 s), with a banner on every chapter"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch first, pinned: the CPU wheel of this version lies on the machine (a bare 'torch' pulls CUDA)
	$(BIN)/python -m pip install -q "torch==2.13.0"
	$(BIN)/python -m pip install -q -e ".[dev,lab]"
	# rfc3987-syntax (an optional extra of jsonschema, pulled in by jupyter-events) builds its Lark grammars at
	# import: 4 s in every process that imports nbformat (each notebook kernel, papermill, jupyter-book), ~50 s of
	# a book build; jsonschema only skips the 'iri' format check without it (python-jsonschema/jsonschema#1392)
	$(BIN)/python -m pip uninstall -q -y rfc3987-syntax
	@touch $(STAMP)

venv: $(STAMP) ## create .venv and install rolnn with its extras (idempotent)

test: $(STAMP) ## run the test suite (physics, data, notebooks)
	$(BIN)/python -m pytest

notebooks: $(STAMP) ## execute every notebook with papermill into book/executed (paper scale; QUICK=1: quick)
	$(BIN)/python tools/run_notebooks.py $(NB_FLAGS)

revalidate: $(STAMP) ## recompute the choices stored with the models (data/choices/: the puppet's gain scale, snapshot scans) by rerunning the notebooks at paper scale
	ROLNN_REVALIDATE=1 $(BIN)/python tools/run_notebooks.py --full

book: notebooks ## execute the notebooks, then build the book (warnings are errors) into book/_build/html
	$(BIN)/python tools/make_claims.py $(CLAIM_FLAGS)
	$(BIN)/python tools/make_paper_map.py
	$(BIN)/python tools/make_status.py
	$(BIN)/jupyter-book build book --config _config.yml --toc $(CURDIR)/book/_toc.yml --path-output book -W -n --keep-going
	@echo "open book/_build/html/index.html"

check-book: $(STAMP) ## open every built page in headless Chromium from 127.0.0.1: external requests, unrendered math, broken links, bare outputs
	$(BIN)/python tools/check_book.py

LAB_FLAGS ?= $(if $(filter 0,$(shell id -u)),--allow-root,)

lab: $(STAMP) ## open the notebooks in JupyterLab with the package installed (--allow-root where the user is root)
	$(BIN)/jupyter lab notebooks/ $(LAB_FLAGS)

bench: $(STAMP) ## benchmarks: data, simulation, training and derivative speed (writes results/bench_*.json)
	$(BIN)/python benchmarks/bench_pendulum.py
	$(BIN)/python benchmarks/bench_rolnn.py
	$(BIN)/python benchmarks/bench_control.py

coupled: $(STAMP) ## the coupled stress test at paper scale: chapters 02-04 on variant coupled into results/coupled/ (the book quotes them)
	ROLNN_FIGURES=$(CURDIR)/build/coupled/figures $(BIN)/python tools/run_notebooks.py --full --out build/coupled -p "variant='coupled'" \
		notebooks/02_learning.ipynb notebooks/03_regulation.ipynb notebooks/04_tracking.ipynb

train: $(STAMP) ## paper-scale RO-LNN training into data/checkpoints/ (resumes; MINUTES=n stops after n min; SYSTEM=puppet)
	$(BIN)/python -m rolnn train --system $(or $(SYSTEM),pendulum) $(if $(MINUTES),--max-minutes $(MINUTES),)

sweep: $(STAMP) ## the orthogonality sweep through Dask: exact angles (results/orthogonality.json); SWEEP=coupling trains the sweep
	$(BIN)/python -m rolnn sweep $(or $(SWEEP),exact)

lint: $(STAMP) ## ruff on the library, tests, benchmarks, tools and notebooks
	$(BIN)/ruff check rolnn tests benchmarks tools notebooks

clean: ## remove the built book and executed notebooks (keeps .venv and the data cache)
	rm -rf book/_build book/executed

.PHONY: help venv test notebooks revalidate book check-book lab bench train coupled sweep lint clean
