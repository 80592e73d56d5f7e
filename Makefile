# Two commands on a fresh machine: `make demo` and `make test` (README).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# make test: the tests that do not run on the wall clock in this many processes (pytest-xdist), then the
# real-time ones (ROS nodes, emulated drives, valve threads) alone, so that no other test starves them.
TEST_WORKERS ?= 2
# What `make test` needs before it runs: the venv made from the lock (test-latest/test-oldest pass their own).
TEST_VENV ?= $(STAMP)
PYTEST := $(VENV)/bin/python -m pytest -q -p no:cacheprovider --durations=20

# bash for pipefail: pip's output goes through a filter (below) and its exit status must survive it.
SHELL := bash
.SHELLFLAGS := -o pipefail -c

# The lock (requirements.lock): exact versions and hashes of everything .venv holds (the default install, the
# test, ros and gpio extras (gpio: the valve tests on gpiozero's mock pins), the build backend, pip), for CPython
# 3.11 on x86-64 Linux (glibc 2.36), made by `make lock` with uv from pyproject.toml. torch is the CPU build: a
# wheel in $(FIND_LINKS) (pip's config on these machines lists it, so `pip install -r requirements.lock` finds it).
LOCK          := requirements.lock
EXTRAS        := test,ros,gpio
comma         := ,
LOCK_PLATFORM := x86_64-manylinux_2_36
FIND_LINKS    ?= /opt/wheels
TORCH_BUILD   := +cpu
UV_VERSION    := 0.13.15
UV            := build/uv/bin/uv
# Beside the project's ranges: the build backend (pyproject's build-system.requires, so the editable install
# needs nothing outside the lock), torch's CPU build, and for the lock pip itself.
EXTRA_REQS = $(PYTHON) -c 'import tomllib; p = tomllib.load(open("pyproject.toml", "rb")); \
	t = [r + "$(TORCH_BUILD)" for r in p["project"]["dependencies"] if r.startswith("torch==")]; \
	print(*p["build-system"]["requires"], *t, $(1) sep="\n")'
# pip's config here names two local indexes that hold a few hundred packages; for every other package pip warns
# "Location ... is ignored: it is neither a file nor a directory" (twice a package). Only that line is dropped.
PIP_FILTER := grep -v 'is neither a file nor a directory' || true

.PHONY: demo test bench soak lint typecheck venv clean lock test-latest test-oldest venv-latest venv-oldest

venv: $(STAMP)

# A changed lock makes a new venv (so a package the lock dropped goes too) holding exactly the lock; then the
# project itself (editable, no dependencies, built with the locked setuptools), again when pyproject.toml changes.
$(VENV)/.locked: $(LOCK)
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --require-hashes --no-deps -r $(LOCK) 2>&1 | { $(PIP_FILTER); }
	touch $@

$(STAMP): $(VENV)/.locked pyproject.toml
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e . 2>&1 | { $(PIP_FILTER); }
	$(PY) -m pip check
	touch $@

demo: $(STAMP)
	$(VENV)/bin/bonnbot-opt demo

test: $(TEST_VENV)
	$(VENV)/bin/ruff check .
	$(if $(NO_TYPECHECK),@echo "typecheck skipped: $(NO_TYPECHECK)",$(MAKE) --no-print-directory typecheck TEST_VENV=)
	$(PYTEST) -m "not realtime" -n $(TEST_WORKERS) --dist loadfile
	$(PYTEST) -m realtime

# mypy cannot follow setuptools' package-dir mapping (formulations/, solvers/, hardware/ install as
# bonnbot_opt.*), so it checks a tree of symlinks laid out as installed. Settings: [tool.mypy] in pyproject.
MYPY_TREE := build/mypy-tree
typecheck: $(TEST_VENV)
	rm -rf $(MYPY_TREE) && mkdir -p $(MYPY_TREE)/bonnbot_opt
	ln -s $(CURDIR)/bonnbot_opt/*.py $(CURDIR)/bonnbot_opt/*/ $(MYPY_TREE)/bonnbot_opt/
	ln -s $(CURDIR)/formulations $(CURDIR)/solvers $(CURDIR)/hardware $(MYPY_TREE)/bonnbot_opt/
	cd $(MYPY_TREE) && $(CURDIR)/$(VENV)/bin/mypy --config-file $(CURDIR)/pyproject.toml \
		--cache-dir $(CURDIR)/build/mypy-cache -p bonnbot_opt

bench: $(STAMP)
	$(PY) -m benchmarks

# make soak (DESIGN §17; not part of make test, ~80 min, real time: run it on a quiet machine): the fault campaign of
# >= 200 random faults on 4 emulated axes, its reference and the whole field clean (3 x 15 min), 20 SIGKILLs of a
# controller with a valve open, the controller node behind the lossy link, and the full chain behind it against a
# clean run (build/soak/lossy.json),
# then the 30-minute soak at λ = 20 (SOAK_MINUTES; per-minute table printed, build/soak/soak.json). Short versions
# of each run in make test.
SOAK_OUT ?= build/soak
SOAK_MINUTES ?= 30
soak: $(STAMP)
	mkdir -p $(SOAK_OUT)
	$(VENV)/bin/bonnbot-opt run --emulate --chaos 23 --duration 900 --format json > $(SOAK_OUT)/campaign.json \
		2> $(SOAK_OUT)/campaign.log; rc=$$?; $(PY) -c "import json,sys; d=json.load(open('$(SOAK_OUT)/campaign.json')); \
		print('campaign:', json.dumps({k: d[k] for k in ('checks', 'trip_latency_ms', 'recovery_ms', 'between_faults', \
		'planned', 'hit', 'lost_to_faults', 'cycles', 'overruns')}))"; test $$rc = 0
	BONNBOT_SOAK_KILLS=20 $(PY) -m pytest -q -p no:cacheprovider tests/hardware/test_valve_watchdog.py -k sigkill_of
	$(PY) -m pytest -q -p no:cacheprovider tests/ros/test_lossy_link.py tests/ros/test_ros_controller.py -k lossy
	$(VENV)/bin/bonnbot-opt ros bringup --player --config examples/ros/lossy.toml --compare-clean \
		--lossy loss=0.1,dup=0.05,reorder=0.05,delay=0-0.2,seed=23 --report $(SOAK_OUT)/lossy.json > /dev/null \
		2> $(SOAK_OUT)/lossy.log; rc=$$?; $(PY) -c "import json; d=json.load(open('$(SOAK_OUT)/lossy.json')); \
		print('lossy:', json.dumps({k: d[k] for k in ('hits_lossy_vs_clean', 'checks', 'controller_inputs')}))"; test $$rc = 0
	$(VENV)/bin/bonnbot-opt run --emulate --soak $(SOAK_MINUTES) --format json > $(SOAK_OUT)/soak.json \
		2> $(SOAK_OUT)/soak.log; rc=$$?; $(PY) -c "import json,sys; from bonnbot_opt.sim.soak import soak_table; \
		sys.stdout.write(soak_table(json.load(open('$(SOAK_OUT)/soak.json'))))"; test $$rc = 0

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# uv, in a venv of its own (never in .venv, which is exactly the lock): it resolves; pip installs the lock.
$(UV):
	rm -rf build/uv
	$(PYTHON) -m venv build/uv
	build/uv/bin/pip install --quiet uv==$(UV_VERSION) 2>&1 | { $(PIP_FILTER); }

# Regenerate the lock from pyproject.toml's ranges (newest versions that fit) after changing a dependency, or to
# move to newer versions once `make test-latest` passes.
lock: $(UV)
	$(call EXTRA_REQS,"pip"$(comma)) | $(UV) pip compile --quiet pyproject.toml - $(patsubst %,--extra %,$(subst $(comma), ,$(EXTRAS))) --generate-hashes \
		--python-version 3.11 --python-platform $(LOCK_PLATFORM) --find-links $(FIND_LINKS) \
		--custom-compile-command 'make lock' -o $(LOCK)

# The upgrade check (before moving the lock) and the floor check: the whole `make test` in a venv resolved from
# pyproject.toml's ranges, not from the lock: the newest versions (test-latest) or the lowest that the direct
# dependencies allow (test-oldest). venv-latest/venv-oldest make the venv only (build/venv-*/freeze.txt: what
# it got).
venv-latest venv-oldest: venv-%: $(UV)
	$(PYTHON) -m venv --clear build/venv-$*
	$(call EXTRA_REQS) | $(UV) pip install --quiet --python build/venv-$*/bin/python \
		--resolution $(if $(filter oldest,$*),lowest-direct,highest) --find-links $(FIND_LINKS) -e '.[$(EXTRAS)]' -r -
	$(UV) pip freeze --python build/venv-$*/bin/python --exclude-editable > build/venv-$*/freeze.txt

# test-oldest leaves mypy out: its verdict is the stubs' of the numpy it reads (with numpy 2.0, 2.3, 2.4.0: 151, 7,
# 1 errors; 0 with the lock's 2.4.6), a property of the checker's set-up, not of what the code needs at run time.
test-latest: venv-latest
	$(MAKE) --no-print-directory test VENV=build/venv-latest TEST_VENV=

test-oldest: venv-oldest
	$(MAKE) --no-print-directory test VENV=build/venv-oldest TEST_VENV= \
		NO_TYPECHECK="mypy's verdict depends on numpy's stubs, and this venv has numpy's oldest"

clean:
	rm -rf $(VENV) build dist .mypy_cache *.egg-info .pytest_cache .ruff_cache
