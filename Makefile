# vpigeon: the README's two commands.
#   make demo   create .venv, install, run the main job on the bundled default
#   make test   create .venv, install, run every test
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test clean

EXTRAS := test,nwb
PIPLOG := $(VENV)/pip.log

# pip's output goes to .venv/pip.log and is shown only when an install fails.
$(STAMP): pyproject.toml
	@echo "installing vpigeon[$(EXTRAS)] into $(VENV) (log: $(PIPLOG))"
	@$(PYTHON) -m venv $(VENV)
	@$(PY) -m pip install -q --upgrade pip > $(PIPLOG) 2>&1 || { cat $(PIPLOG); exit 1; }
	@$(PY) -m pip install -q -e '.[$(EXTRAS)]' >> $(PIPLOG) 2>&1 || { cat $(PIPLOG); exit 1; }
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/vpigeon demo

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) demo-out

# rebuild controller/default_bundle from its recipe (model_export/recipe.py; docs/bundle.md)
.PHONY: bundle
bundle: $(STAMP)
	OPENBLAS_NUM_THREADS=1 nice -n 10 $(PY) -m model_export.recipe
