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

# The main job: a short phased-AMP training run on walk (~5 min on 2 cores), then its evaluation.
RUN_DIR ?= runs/walk-phased
RUN_ARGS ?= --motion walk --schedule phased --iterations 1200 --update-interval 10 --overlap --seed 0
run: $(STAMP)
	@if [ -f $(RUN_DIR)/summary.json ]; then \
	  echo "$(RUN_DIR) already holds a finished run: evaluating it (rm -r $(RUN_DIR) to train afresh)"; \
	elif ls $(RUN_DIR)/checkpoints/step-*.pt >/dev/null 2>&1; then \
	  $(BIN)/phased-amp train --resume --out $(RUN_DIR); \
	else \
	  $(BIN)/phased-amp train $(RUN_ARGS) --out $(RUN_DIR); \
	fi
	$(BIN)/phased-amp eval --run $(RUN_DIR) --episodes 10
	@echo "curves: $(RUN_DIR)/curves.png   metrics: $(RUN_DIR)/metrics.jsonl   evaluation: $(RUN_DIR)/eval.json"

# The monitoring tests start a real Prometheus on loopback: install Debian's package when it is missing.
prometheus:
	@command -v prometheus >/dev/null || { \
	  echo "installing Debian's prometheus (needed by the monitoring tests)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends prometheus >/dev/null; }

test: $(STAMP) prometheus
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python -m benchmarks all --json bench.json

clean:
	rm -rf $(VENV) runs bench.json .pytest_cache
