# flighttrain: `make report` runs the main job, `make test` the test suite.
# Both create the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test report bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python tests/run_suite.py

# the registered blind benchmark's detection limits, once its run has written them
LIMITS := experiments/results/detection_limits.json
LIMITS_OPT := $(if $(wildcard $(LIMITS)),--detection-limits $(LIMITS))

# Everything from scratch on the small-scale data (SYNTHETIC) and the published thesis
# P-P table (real, Tables 4.6/4.8): fit, diagnosis, transfer, uncertainty, sweeps; the
# answer comes from the table since the folder is synthetic. The page is
# out/report/report.html, each stage's time benchmarks/results/.
report: $(STAMP)
	$(BIN)/flighttrain report data/imu/smallscale --pp-table data/thesis/measured_pp.csv \
		--run-design spb2:p6m90 $(LIMITS_OPT) \
		--out out/report --stages-json benchmarks/results/report_stages.json
	@echo "open $(CURDIR)/out/report/report.html"

bench: $(STAMP)
	$(BIN)/python benchmarks/run.py

clean:
	rm -rf $(VENV) out report .pytest_cache
