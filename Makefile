# oitrack: two commands on a fresh clone: `make run` and `make test`.
PY ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: install run test bench clean browser

$(VPY):
	$(PY) -m venv $(VENV)

$(STAMP): $(VPY) pyproject.toml
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e '.[test,bench]'
	# test-only: the independent pivot calibration (tests/calib_wizard/test_pivot.py). --no-deps: it
	# asks for opencv-contrib, which would shadow our opencv-python-headless; its pivot functions
	# need only numpy and scipy.
	$(VPY) -m pip install --quiet --no-deps 'scikit-surgerycalibration==1.2.6'
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"  # compile the numba kernels into the cache now
	touch $(STAMP)

install: $(STAMP)

run: install
	$(VENV)/bin/oitrack serve

test: install browser
	$(VPY) -c "from fusion.tracker import warm_up; warm_up()"  # compile the numba kernels once, outside any test
	$(VPY) -m pytest -q

# Debian's chromium for the browser tests (Playwright drives it; no browser is downloaded)
browser:
	@[ -x /usr/bin/chromium ] || { if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "make: installing Debian's chromium for the browser tests"; \
	  DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null; \
	else echo "make: /usr/bin/chromium is missing and this is not root: the browser tests will skip (CI fails them); sudo apt-get install chromium"; fi; }

bench: install
	$(VPY) -m bench.run

clean:
	rm -rf $(VENV) build *.egg-info
