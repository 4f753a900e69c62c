# Everything starts from python3 and make: each target builds .venv first if it is missing or stale.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test test-unit lint typecheck test-sitl sitl-ardupilot sitl-px4 bench soak clean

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

test: venv
	$(BIN)/python -m pytest -q

# The unit tests alone (no sockets): about a minute and a half, for the edit-test loop.
test-unit: venv
	$(BIN)/python -m pytest -q tests/unit tests/conformance

# Habits that run in CI too (.ci/run): ruff at the project's settings, mypy --strict.
lint: venv
	$(BIN)/ruff check gcs_alloc sitl_mock tests benchmarks scripts

typecheck: venv
	$(BIN)/mypy gcs_alloc sitl_mock scripts/gen_mavlink_vocab.py

# Real autopilots, outside `make test`: build the SITL binaries from a source checkout you point
# at (the scripts say what they need), then fly gcs-alloc against them (README: Real autopilots).
sitl-ardupilot:
	scripts/sitl/build-ardupilot.sh

sitl-px4:
	scripts/sitl/build-px4.sh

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
