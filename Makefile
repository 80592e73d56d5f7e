# Two commands on a fresh machine: `make demo` and `make test` (README).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
EXTRAS ?= test,ros
# make test: the tests that do not run on the wall clock in this many processes (pytest-xdist), then the
# real-time ones (ROS nodes, emulated drives, valve threads) alone, so that no other test starves them.
TEST_WORKERS ?= 2

.PHONY: demo test bench lint typecheck venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/bonnbot-opt demo

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(MAKE) --no-print-directory typecheck
	$(PY) -m pytest -q -p no:cacheprovider -m "not realtime" -n $(TEST_WORKERS) --dist loadfile
	$(PY) -m pytest -q -p no:cacheprovider -m realtime

# mypy cannot follow setuptools' package-dir mapping (formulations/, solvers/, hardware/ install as
# bonnbot_opt.*), so it checks a tree of symlinks laid out as installed. Settings: [tool.mypy] in pyproject.
MYPY_TREE := build/mypy-tree
typecheck: $(STAMP)
	rm -rf $(MYPY_TREE) && mkdir -p $(MYPY_TREE)/bonnbot_opt
	ln -s $(CURDIR)/bonnbot_opt/*.py $(CURDIR)/bonnbot_opt/*/ $(MYPY_TREE)/bonnbot_opt/
	ln -s $(CURDIR)/formulations $(CURDIR)/solvers $(CURDIR)/hardware $(MYPY_TREE)/bonnbot_opt/
	cd $(MYPY_TREE) && $(CURDIR)/$(VENV)/bin/mypy --config-file $(CURDIR)/pyproject.toml \
		--cache-dir $(CURDIR)/build/mypy-cache -p bonnbot_opt

bench: $(STAMP)
	$(PY) -m benchmarks

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build dist .mypy_cache *.egg-info .pytest_cache .ruff_cache
