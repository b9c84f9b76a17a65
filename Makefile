# oitrack: two commands on a fresh clone: `make run` and `make test`.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test bench clean browser pg-server test-deps

$(VPY):
	$(PY) -m venv $(VENV)

$(STAMP): $(VPY) pyproject.toml
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test,bench,fleet]'
	# test-only: the independent pivot calibration (tests/calib_wizard/test_pivot.py). --no-deps: it
	# asks for opencv-contrib, which would shadow our opencv-python-headless; its pivot functions
	# need only numpy and scipy.
	$(VPY) -m pip install --quiet --no-deps 'scikit-surgerycalibration==1.2.6'
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"  # compile the numba kernels into the cache now
	touch $(STAMP)

# the compiled kernels' cache, refilled when a kernel module changes (a pull that adds kernels would
# otherwise compile them at the first replay, on the fusion thread's first frames, not here)
KERNELS := $(VENV)/.kernels
KERNEL_SRC := $(wildcard fusion/*.py sensor/_decode_kernels.py pipeline/_csv_kernels.py)
$(KERNELS): $(STAMP) $(KERNEL_SRC)
	# numba keys a cached kernel on its own file only: one that calls a changed kernel of another
	# file (imu_run -> propagate) would load its stale machine code. Start the cache afresh.
	find fusion sensor pipeline -name '*.nb[ic]' -delete
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"
	touch $(KERNELS)

install: $(STAMP) $(KERNELS)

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

test: install browser pg-server test-deps
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"  # compile the numba kernels once, outside any test
	$(VPY) -m ruff check .
	$(VPY) -m pytest -q

# Debian's chromium for the browser tests (Playwright drives it; no browser is downloaded)
browser:
	@[ -x /usr/bin/chromium ] || { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "make: installing Debian's chromium for the browser tests"; \
	  DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; \
	else echo "make: /usr/bin/chromium is missing and this is not root: the browser tests will skip (CI fails them); sudo apt-get install chromium"; fi; }

# PostgreSQL server binaries for the two-backend storage tests (Debian's postgresql; tests skip
# without it on a developer machine and fail under CI)
pg-server:
	@$(VPY) -c "import sys; from storage.pgcluster import find_bindir; sys.exit(find_bindir() is None)" 2>/dev/null || \
	  { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	      echo "make: installing Debian's postgresql (for the PostgreSQL tests)"; \
	      DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql >/dev/null || \
	      { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends postgresql >/dev/null; }; \
	    else echo "make: PostgreSQL server not found (apt-get install postgresql as root); its tests will skip"; fi; }

bench: install
	$(VPY) -m bench.run

clean:
	rm -rf $(VENV) build *.egg-info
