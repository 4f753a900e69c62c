# Everything starts from python3 and make: each target builds .venv first if it is missing or stale.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench clean

venv: $(STAMP)

# Re-installs whenever pyproject.toml or the pins change. constraints.txt pins every
# transitive dependency and the build backend (PIP_CONSTRAINT reaches pip's isolated build
# environment too), so a fresh install next month resolves to the same versions.
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	PIP_CONSTRAINT=constraints.txt $(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

demo: venv
	$(BIN)/gcs-alloc paper --out logs/paper-scenarios.png

test: venv
	$(BIN)/python -m pytest -q

bench: venv
	@for b in benchmarks/*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info
