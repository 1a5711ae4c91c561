# Two commands do all the set-up on a fresh machine:
#   make demo   generate a labelled city, render it, write previews (bootstraps .venv)
#   make test   run the test suite (bootstraps .venv)
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch (the torch backend of the rasterizer; GPU support is optional). On this project's
# machines `pip install torch==2.13.0` takes a local CPU wheel; elsewhere pick a CPU/CUDA build yourself.
TORCH_SPEC ?= torch==2.13.0
EXTRAS ?= test,torch,segment,sam,serve,store,ray
DEMO_DIR ?= out/demo
DEMO_GAUSSIANS ?= 300000

.PHONY: demo test venv bytecode bench clean

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)"
	$(PY) -m pip install -q -e ".[$(EXTRAS)]"
	touch $@

# byte-compile the package as a regular install would (an editable install leaves that to the first import,
# which a PYTHONDONTWRITEBYTECODE environment never does: every `qg` run would recompile ~60 modules)
bytecode: venv
	$(PY) -m compileall -q qg_dist jobs >/dev/null

test: venv bytecode
	$(PY) -m pytest -q

demo: venv bytecode
	$(VENV)/bin/qg demo --out $(DEMO_DIR) --gaussians $(DEMO_GAUSSIANS)

bench: venv
	$(PY) bench/render.py

clean:
	rm -rf $(VENV) out .pytest_cache
