# Everything starts from python3 and make: each target builds .venv first if it is missing or stale.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-unit lint typecheck test-sitl sitl-ardupilot sitl-px4 sitl-sources-check bench soak clean

venv: $(STAMP)

# Re-installs whenever pyproject.toml or the pins change. constraints.txt pins every
# transitive dependency and the build backend (PIP_CONSTRAINT reaches pip's isolated build
# environment too), so a fresh install next month resolves to the same versions.
$(STAMP): pyproject.toml constraints.txt Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	PIP_CONSTRAINT=constraints.txt $(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test,dev]'
	# MAVProxy, the operator's GCS in tests/integration/test_gcs_mavproxy.py, without the GUI
	# packages it declares (vtk, opencv: 1.4 GB installed) that its headless use never imports.
	PIP_CONSTRAINT=constraints.txt $(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps MAVProxy pyserial pynmeagps defusedxml
	touch $(STAMP)

# The main job on an embedded default: a mock fleet of the paper's scenario 2 and the daemon
# against it until every vehicle has reached its task; then the paper reproduction.
demo: venv
	$(BIN)/gcs-alloc demo
	$(BIN)/gcs-alloc paper --out logs/paper-scenarios.png

# Two workers (pytest-xdist): the daemon's integration tests one at a time on one, the rest on
# the other (tests/integration/conftest.py); about 7 minutes on 2 cores.
test: venv
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

# The unit tests alone (no sockets): about a minute and a half, for the edit-test loop.
test-unit: venv
	$(BIN)/python -m pytest -q tests/unit tests/conformance

# Habits that run in CI too (.ci/run): ruff at the project's settings, mypy --strict.
lint: venv
	$(BIN)/ruff check gcs_alloc sitl_mock tests benchmarks scripts

typecheck: venv
	$(BIN)/mypy gcs_alloc sitl_mock scripts/gen_mavlink_vocab.py

# Real autopilots, outside `make test`: build the SITL binaries, then fly gcs-alloc against them
# (README: Real autopilots). With ARDUPILOT_SRC / PX4_SRC set, from that checkout, as before;
# without, the pinned sources are first got (scripts/sitl/get-*.sh: idempotent, a rerun only
# verifies) into $(SITL_SRC_DIR)/ardupilot or /px4, outside the repository, from GIT_BASE
# (default https://github.com; GIT_BASE=/work/.mirror for the local mirrors, GIT_LAYOUT to map
# owner/name otherwise: see the scripts' --help).
SITL_SRC_DIR ?= $(abspath $(CURDIR)/..)/sitl-src

sitl-ardupilot:
	@if [ -n "$(ARDUPILOT_SRC)" ]; then \
	  ARDUPILOT_SRC="$(ARDUPILOT_SRC)" scripts/sitl/build-ardupilot.sh; \
	else \
	  scripts/sitl/get-ardupilot.sh "$(SITL_SRC_DIR)/ardupilot" && \
	  ARDUPILOT_SRC="$(SITL_SRC_DIR)/ardupilot" scripts/sitl/build-ardupilot.sh; \
	fi

sitl-px4:
	@if [ -n "$(PX4_SRC)" ]; then \
	  PX4_SRC="$(PX4_SRC)" scripts/sitl/build-px4.sh; \
	else \
	  scripts/sitl/get-px4.sh "$(SITL_SRC_DIR)/px4" && \
	  PX4_SRC="$(SITL_SRC_DIR)/px4" scripts/sitl/build-px4.sh; \
	fi

# The get scripts checked for real (20-30 s here, ~1 GB in /tmp, no build): both trees from
# the mirrors at GIT_BASE (default /work/.mirror) into /tmp/getsrc-test, every commit checked
# against the pins and /work/sitl; see tests/sitl/check-get-sources.sh.
sitl-sources-check:
	tests/sitl/check-get-sources.sh

test-sitl: venv
	$(BIN)/python -m pytest -q -m sitl -s tests/sitl

# Every benchmark but the soak (30 minutes by default: `make soak`).
bench: venv
	@for b in benchmarks/*.py; do case $$b in */soak.py) continue;; esac; \
	  echo "== $$b"; $(BIN)/python $$b || exit 1; done

soak: venv
	$(BIN)/python benchmarks/soak.py

clean:
	rm -rf $(VENV) build *.egg-info
