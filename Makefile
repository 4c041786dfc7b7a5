# The two commands of the README: `make demo` and `make test`. Both create .venv/ and install what
# is missing first (a stamp file keeps a second run from reinstalling).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test bench docs reference-bags clean

$(STAMP): requirements.txt requirements-test.txt setup.py setup.cfg package.xml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else \
	  "backlash_control: the ROS 2 Jazzy wheels need Python 3.11; set PYTHON=python3.11")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-test.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps -e .
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/backlash-testbench reproduce --mode processes --figures out/figures

test: $(STAMP)
	$(PY) -m pytest -q test

bench: $(STAMP)
	$(PY) bench/bench_core.py
	$(PY) bench/bench_ros.py
	$(PY) bench/bench_bridge.py

docs: $(STAMP)
	$(BIN)/backlash-testbench reproduce --sensitivity --figures docs > docs/reproduce.txt

# One small recorded run per paper scenario, kept in the repository (bags/reference/).
SCENARIOS := fig13 fig14 fig15 fig16 fig17
reference-bags: $(STAMP)
	rm -rf bags/reference
	for s in $(SCENARIOS); do \
	  $(BIN)/backlash-testbench run --scenario $$s --bag-dir bags/reference/$$s --compress || exit 1; \
	  rm -rf bags/reference/$$s/logs; \
	done

clean:
	rm -rf $(VENV) build install log out
