# Fresh-machine entry points: `make demo` and `make test`.
# Everything is set up from the package registries into .venv; a second run reuses it.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-stamp
ACTIVATE := . $(VENV)/bin/activate
# colcon's console output plus pytest's own summary line reach the console.
COLCON_TEST_ARGS ?= --event-handlers console_direct+ --return-code-on-test-failure
PYTEST_ARGS ?= -ra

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
