# The two commands of the README: `make demo` and `make test`. Both create .venv/ and install what
# is missing first (a stamp file keeps a second run from reinstalling).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# uv installs the same resolution as pip in a fraction of its time (30 s against 90-110 s on a
# fresh clone here); pip alone where uv cannot be had. Bytecode is compiled at install, the
# package's own too: this machine sets PYTHONDONTWRITEBYTECODE, so without it every process
# (hundreds in the suite) would compile numpy, scipy, rclpy and ours again.
PIP    := $(PY) -m pip --disable-pip-version-check
UV     := $(PY) -m uv pip install --quiet --compile-bytecode --python $(PY)

.PHONY: install demo test test-fast test-loaded bench soak faults docs docs-reference docs-html \
  reference-bags clean

$(STAMP): requirements.txt requirements-test.txt setup.py setup.cfg package.xml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else \
	  "backlash_control: the ROS 2 Jazzy wheels need Python 3.11; set PYTHON=python3.11")'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet uv && $(UV) -r requirements-test.txt && $(UV) --no-deps -e . \
	  || { $(PIP) install --quiet -r requirements-test.txt && $(PIP) install --quiet --no-deps -e .; }
	$(PY) -m compileall -q backlash_control plant_node
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/backlash-testbench reproduce --mode processes --figures out/figures

# The suite on parallel workers (pytest-xdist; each worker on ROS domains of its own, the tests
# that share a recorded run in one worker), every test under a time limit (pytest-timeout), the
# ten slowest printed at the end. TEST_WORKERS=1 runs it in one process.
TEST_WORKERS ?= 3
PYTEST := $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup --durations 10

test: $(STAMP)
	$(PYTEST) test

# The inner loop: everything but the tests that start nodes over DDS (marker `ros`).
test-fast: $(STAMP)
	$(PYTEST) -m "not ros" test

# The suite beside a CPU hog on one core (a busy loop pinned to the last CPU): what a loaded CI
# machine does to timing. Run it before you stop.
test-loaded: $(STAMP)
	@cpu=$$(($$(nproc) - 1)); taskset -c $$cpu $(PY) -c 'while True: pass' & hog=$$!; \
	  trap "kill $$hog" EXIT; echo "CPU hog (pid $$hog) on CPU $$cpu"; $(PYTEST) test

# The fault campaign: kill -9 of each node and of the launcher, signals, concurrent runs, and the
# watchdog tried 20 times on the wall clock; prints a table, exit 1 if anything failed.
faults: $(STAMP)
	$(PY) bench/faults.py --tries 20

# A long recorded run at the bench profile, minute by minute: memory of every process, rate,
# age-1 fraction, the bag; exit 1 if memory grew or a figure drifted. SOAK_S=3600 for an hour.
SOAK_S ?= 600
soak: $(STAMP)
	$(PY) bench/soak.py --seconds $(SOAK_S)

bench: $(STAMP)
	$(PY) bench/bench_chain.py
	$(PY) bench/bench_core.py
	$(PY) bench/bench_ros.py
	$(PY) bench/bench_bridge.py
	$(PY) bench/bench_population.py

# A worn gear on the simulated bench (more backlash, a softer, less damped mesh), identified from
# its own recorded experiments, and a Kpf sweep on the nominal bench.
WORN := --set plant.model.backlash=0.026 --set plant.model.K_gear=1500.0 --set plant.model.c_gear=0.035
# Fig. 7 on the bench: a small chirp (the gear stays in contact at Kpf = 1) under a PID without the
# eq. (19) Kd (with it the loop at Kpf = 0 is unstable when sampled and has no linear response).
FIG7 := --torque-amplitude 0.05 --set speed_controller.gains_from_design=false \
  --set speed_controller.Kp=0.435 --set speed_controller.Ki=14.26 --set speed_controller.Kd=0.0
# The reference pages generated from the code (parameters, topics, command line, API index).
docs-reference: $(STAMP)
	$(PY) docs/generate_reference.py

# The manual as HTML (Sphinx, myst-parser, numpydoc; warnings are errors) in docs/_build/html.
docs-html: docs-reference
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html

docs: $(STAMP)
	$(BIN)/backlash-testbench reproduce --sensitivity --figures docs > docs/reproduce.txt
	rm -rf out/docs-bags
	$(BIN)/backlash-testbench excite --kind chirp --composed $(WORN) --bag-dir out/docs-bags/chirp
	$(BIN)/backlash-testbench excite --kind reversal --composed $(WORN) --bag-dir out/docs-bags/reversal
	$(BIN)/backlash-testbench identify out/docs-bags/chirp out/docs-bags/reversal \
	  --write-params docs/identified.yaml --plot docs/identify.png > docs/identify.txt
	$(BIN)/backlash-testbench sweep --param gear_torque_compensator.Kpf --values 0:1:0.05 \
	  --scenario fig16 --composed --set plant.allow_unstable_start=true \
	  --bag-root out/docs-bags --plot docs/sweep.png > docs/sweep.txt
	for k in 0 1; do $(BIN)/backlash-testbench excite --kind chirp --composed $(FIG7) \
	  --set gear_torque_compensator.Kpf=$$k --bag-dir out/docs-bags/fig7_kpf$$k || exit 1; done
	$(BIN)/backlash-testbench measure-e out/docs-bags/fig7_kpf0 out/docs-bags/fig7_kpf1 \
	  --plot docs/fig07_bench.png > docs/fig07_bench.txt
	rm -rf out/docs-robust
	$(BIN)/backlash-testbench robust --spread config/spread.yaml --samples 500 --workers 2 \
	  --output out/docs-robust > docs/robust.txt
	cp out/docs-robust/robust.png docs/robust.png
	$(BIN)/backlash-testbench whatif bags/reference/fig16 --node gear_torque_observer \
	  --set gear_torque_observer.bandwidth=2000 --output out/docs-bags/whatif \
	  --plot docs/whatif_observer.png > docs/whatif_observer.txt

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
