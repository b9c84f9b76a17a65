# oitrack: two commands on a fresh clone: `make run` and `make test`.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test bench clean test-deps

$(VPY):
	$(PY) -m venv $(VENV)

$(STAMP): $(VPY) pyproject.toml
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test]'
	# test-only: the independent pivot calibration (tests/calib_wizard/test_pivot.py). --no-deps: it
	# asks for opencv-contrib, which would shadow our opencv-python-headless; its pivot functions
	# need only numpy and scipy.
	$(VPY) -m pip install --quiet --no-deps 'scikit-surgerycalibration==1.2.6'
	touch $(STAMP)

install: $(STAMP)

run: install
	$(VENV)/bin/oitrack serve

# Debian packages the tests use beyond Python: installed when missing and we are root, else one line
IGTL_DEPS := /usr/include/openigtlink/igtlTransformMessage.h /usr/share/doc/openigtlink-examples/examples/Receiver/ReceiveClient.cxx
test-deps:
	@for f in $(IGTL_DEPS); do [ -e $$f ] || missing=1; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then echo "make: installing libopenigtlink-dev openigtlink-examples"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	      libopenigtlink-dev openigtlink-examples g++ >/dev/null; \
	  else echo "make: OpenIGTLink C++ client tests will skip (as root: apt-get install libopenigtlink-dev openigtlink-examples)"; fi; \
	fi

test: install test-deps
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"  # compile the numba kernels once, outside any test
	$(VPY) -m pytest -q

bench: install
	$(VPY) -m bench.run

clean:
	rm -rf $(VENV) build *.egg-info
