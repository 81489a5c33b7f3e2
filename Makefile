# Two commands do all set-up on a fresh machine:  `make run` (the main job) and `make test` (the suite).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench venv clean prometheus

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

run: $(STAMP)
	$(BIN)/phased-amp motions

# The monitoring tests start a real Prometheus on loopback: install Debian's package when it is missing.
prometheus:
	@command -v prometheus >/dev/null || { \
	  echo "installing Debian's prometheus (needed by the monitoring tests)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends prometheus >/dev/null; }

test: $(STAMP) prometheus
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/phased-amp bench all --json bench.json

clean:
	rm -rf $(VENV) runs bench.json .pytest_cache
