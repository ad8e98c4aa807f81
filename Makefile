# afm_stage: `make demo` and `make test` are all a newcomer types; both set up .venv first.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: venv lock demo test bench fidelity filter-model scan-calibrate bags table41 chapter7 \
	adaptive adaptive-loop scan-demo z-demo frontier lint clean clean-numba

venv: $(STAMP)

# Installs from the committed lock file: a fresh clone gets the versions the tests passed with.
$(STAMP): setup.py setup.cfg package.xml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet -c constraints.txt --upgrade pip
	$(BIN)/pip install --quiet -c constraints.txt -e '.[pip-ros,dev]'
	$(BIN)/python -m afm_controllers.warm --designs config   # numba's cache and the shipped designs: no first start compiles or designs
	touch $(STAMP)

# Re-resolves setup.py's ranges in a fresh environment and pins the result in constraints.txt.
lock:
	PYTHON=$(PYTHON) bash scripts/lock.sh

# The main job: H-infinity + model inverse on the ROS graph, recorded, compared.
demo: venv
	AFM_BIN=$(BIN) bash scripts/demo.sh

# Tests that start no ROS process share the two cores; then the ROS ones, three at a time (each
# on its own ROS_DOMAIN_ID: what relies on discovery must hold on a saturated host); then the
# few timed against the wall clock (1 kHz ticks), alone. Every part runs; any failing fails.
# Three workers on two cores: with two, subprocess start-ups and discovery left a core idle
# (the ROS part 556 -> 436 s, the rest 472-500 -> 437 s). OpenBLAS's own threads could only
# contend with them (busy-waiting), so one each unless exported.
test: venv
	@export OPENBLAS_NUM_THREADS=$${OPENBLAS_NUM_THREADS:-1}; \
	$(BIN)/python -m pytest -q -m 'not ros' -n 3; parallel=$$?; \
	$(BIN)/python -m pytest -q -m 'ros and not alone' -n 3; ros=$$?; \
	$(BIN)/python -m pytest -q -m 'ros and alone'; alone=$$?; \
	echo "make test: tests without ROS exit $$parallel, ROS tests exit $$ros, alone $$alone"; \
	test $$parallel -eq 0 && test $$ros -eq 0 && test $$alone -eq 0

bench: venv
	$(BIN)/afm-hem bench
	$(BIN)/afm-stage-bench
	$(BIN)/afm-stage-bench --realtime 20
	$(BIN)/afm-loop-bench
	$(BIN)/afm-record-bench
	$(BIN)/afm-identify-bench
	$(BIN)/afm-sweep-bench
	$(BIN)/afm-scan-bench
	$(BIN)/afm-startup-bench
	$(BIN)/afm-describe-bench

# Regenerate the committed reference bags (refuses to overwrite: remove them first).
bags: venv
	AFM_BIN=$(BIN) bash scripts/make_reference_bags.sh

fidelity: venv
	$(BIN)/afm-fidelity --params config/closed_loop.yaml --output docs/fidelity

# The closed loop's inverse-filter model, identified from open-loop runs of its truth
# stage at three rates (about 2 minutes).
filter-model: venv
	$(BIN)/afm-identify-stage --params config/closed_loop.yaml \
		--output config/filter_thermal_n24.yaml --force
	$(BIN)/afm-identify-stage --params config/scan.yaml --stage /x/open_loop/stage_sim \
		--N 40 --Ee-max 1.2e6 --minor-loop 1e5 2.1e6 --output config/filter_stack_n40.yaml \
		--force

# The open-loop scanner's calibration for the default scan: copy the printed s and centre
# into config/scan.yaml's open_loop sections (test_open_loop_scanner checks they agree).
scan-calibrate: venv
	rm -f build/scan_calibrated.yaml
	mkdir -p build
	$(BIN)/afm-scan --calibrate build/scan_calibrated.yaml

# Table 4.1 on the shipped seven-loop data (about 4 minutes), Chapter 7 (about 5 minutes) and
# the fixed against the adaptive inverse on a drifting stage (about 15 s).
table41: venv
	$(BIN)/afm-table41 fit --input data/pzt5h_seven_loops.csv --output docs/table41 --force

chapter7: venv
	$(BIN)/afm-chapter7 --params config/chapter7.yaml --output docs/chapter7 --force

adaptive: venv
	$(BIN)/afm-adaptive --params config/chapter7.yaml --output docs/adaptive --heating 1e-5 --force

# The same inside the H-infinity loop (config/closed_loop.yaml, 10 Hz, about 40 s).
adaptive-loop: venv
	$(BIN)/afm-adaptive --closed-loop --params config/closed_loop.yaml --output docs/adaptive_loop \
		--heating 1e-4 --frequency 10 --duration 6 --force

# The virtual scan's images: no feedback, PI, H-infinity + model inverse at two line rates
# (docs/scan, about 4 minutes).
scan-demo: venv
	$(BIN)/afm-scan-demo --output docs/scan --force

# Contact and tapping mode at 1, 2 and 5 lines/s, and tapping's speed limit for
# Q = 100, 400, 1000 and 4000 (docs/scan, about 8 minutes).
z-demo: venv
	$(BIN)/afm-z-demo --output docs/scan --q 100 400 1000 4000 --force

frontier: venv
	$(BIN)/afm-scan-frontier --output docs/scan --force

lint: venv
	$(BIN)/python -m pytest -q test/test_flake8.py test/test_pep257.py

clean:
	rm -rf $(VENV) build install log *.egg-info

# numba does not see edits to the kernels a cached function inlines (docs/testing.md).
clean-numba:
	find afm_stage_sim afm_controllers -name '*.nbi' -delete -o -name '*.nbc' -delete
