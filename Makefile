# Set-up and entry points. Every target creates .venv and installs requirements.txt when needed.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SCENE ?= fountain

.PHONY: venv test demo run report bench clean

# One line of progress per step. The editable install runs with Python's warnings off: setuptools
# warns in a box about the project's own folders (BuildBackendWarning) on every editable install,
# and a newcomer's first screen should be the progress and the demo, not that.
$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || { echo "make: creating $(VENV) (first run only) ..."; $(PYTHON) -m venv $(VENV); }
	@echo "make: installing requirements.txt into $(VENV) (a few minutes the first time) ..."
	@$(PY) -m pip install -q --upgrade pip
	@$(PY) -m pip install -q -r requirements.txt
	@echo "make: installing taichi_quantum itself (editable: your changes take effect without reinstalling) ..."
	@PYTHONWARNINGS=ignore $(PY) -m pip install -q --no-deps -e .
	@touch $(STAMP)

venv: $(STAMP)

# The suite runs on two pytest-xdist workers, a file at a time each (its module fixtures run once;
# the cold-cache suite is compile-bound, one core per process: 857 tests in 528 s instead of 840 s
# on the 2-core VM, docs/test_timing.md). The tests marked "timing" (frame and wall-time bounds)
# then run alone, so that the other worker is not in their figures. pytest exits 5 when it
# collected no test: that is a failure here, not a pass.
test: $(STAMP)
	@$(PY) -m pytest -q -n 2 --dist loadfile -m "not timing" --durations=15; a=$$?; \
	$(PY) -m pytest -q -m timing --durations=5; b=$$?; \
	for rc in $$a $$b; do if [ $$rc -eq 5 ]; then echo "pytest collected no tests"; exit 1; fi; done; \
	if [ $$a -ne 0 ]; then exit $$a; fi; exit $$b

demo: $(STAMP)
	$(PY) -m scenes.demo $(ARGS)

run: $(STAMP)
	$(PY) -m scenes.$(SCENE) $(ARGS)

report: $(STAMP)
	$(PY) -m taichi_quantum.report

bench: $(STAMP)
	$(PY) -m taichi_quantum.bench

clean:
	rm -rf $(VENV) out .pytest_cache
