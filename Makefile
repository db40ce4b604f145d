# Fresh-machine entry points: `make demo` and `make test`.
# Everything is set up from the package registries into .venv; a second run reuses it.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-stamp
ACTIVATE := . $(VENV)/bin/activate
# colcon's console output plus pytest's own summary line reach the console.
COLCON_TEST_ARGS ?= --event-handlers console_direct+ --return-code-on-test-failure
# In random order (pytest-randomly, from requirements.txt, prints the seed; add
# --randomly-seed=N to PYTEST_ARGS to repeat a run), with line and branch coverage of the
# package, the node processes included, printed per module (setup.cfg [coverage:*]).
# colcon runs pytest from build/, hence the absolute paths.
COVERAGE_ARGS ?= --cov=imgp_mapping --cov-config=$(CURDIR)/setup.cfg --cov-report=term-missing \
  --cov-report=xml:$(CURDIR)/build/coverage.xml
PYTEST_ARGS ?= -ra -n 2 --dist loadscope --durations=40 $(COVERAGE_ARGS)

.PHONY: all venv build test demo reproduce bench clean

all: test

$(STAMP): requirements.txt
	$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 needed"'
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

venv: $(STAMP)

build: $(STAMP)
	$(ACTIVATE) && colcon build --base-paths . --packages-select imgp_mapping

test: build
	$(ACTIVATE) && . install/local_setup.sh && \
	  colcon test --base-paths . --packages-select imgp_mapping $(COLCON_TEST_ARGS) \
	    --pytest-args $(PYTEST_ARGS); rc=$$?; \
	  colcon test-result --verbose --test-result-base build/imgp_mapping || rc=1; \
	  exit $$rc

demo: build
	$(ACTIVATE) && . install/local_setup.sh && python -m imgp_mapping demo --out demo_out

reproduce: build
	$(ACTIVATE) && . install/local_setup.sh && python -m imgp_mapping reproduce --out out/reproduce

bench: build
	$(ACTIVATE) && . install/local_setup.sh && python -m imgp_mapping bench --out out/bench

clean:
	rm -rf build install log demo_out out
