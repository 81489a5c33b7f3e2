# Two commands do all set-up on a fresh machine:  `make run` (the main job) and `make test` (the suite).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench venv clean prometheus gl xvfb gpu-check

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

# The main job: the shipped walk policy evaluated and rendered (seconds), then a short phased-AMP training
# run on walk (a few minutes on 2 cores; it learns to stay up longer, not yet to walk), evaluated and rendered.
PRETRAINED ?= pretrained/walk
STEERING ?= pretrained/locomotion
RUN_DIR ?= runs/walk-short
RUN_ARGS ?= --motion walk --schedule phased --iterations 300 --update-interval 10 --seed 0
# The slowest tests, listed after every suite run (the suite aims at about 15 minutes).
PYTEST_ARGS ?= --durations=15
run: $(STAMP) gl
	@mkdir -p runs
	@echo "== the shipped walk policy ($(PRETRAINED)): 20 evaluation episodes and a video =="
	$(BIN)/phased-amp eval --run $(PRETRAINED) --out runs/pretrained-walk-eval.json > /dev/null
	@$(BIN)/python -c "import json; r = json.load(open('runs/pretrained-walk-eval.json')); print('  fall rate %.2f, episode length %.0f of 300 steps, forward speed %.2f of the clip\'s %.2f m/s, pose error %.3f, %.2f targets per episode' % (r['fall_rate'], r['episode_length_mean'], r['forward_speed_mean'], r['clip_speed'], r['pose_error'], r['targets_per_episode']))"
	$(BIN)/phased-amp render --run $(PRETRAINED) --out runs/pretrained-walk.mp4
	@echo "== the shipped steering policy ($(STEERING)): targets anywhere, ahead, to the side and behind, and a video =="
	$(BIN)/phased-amp eval --run $(STEERING) --directions 24 --out runs/pretrained-locomotion-eval.json > /dev/null
	@$(BIN)/python -c "import json; r = json.load(open('runs/pretrained-locomotion-eval.json')); p = r['direction_probe']; print('  fall rate %.2f, pose error %.3f against the dataset, %.2f targets per episode; ahead / side / behind %.2f / %.2f / %.2f (paths from above: runs/pretrained-locomotion-eval_paths.png, runs/pretrained-locomotion-eval_probe_paths.png)' % (r['fall_rate'], r['pose_error'], r['targets_per_episode'], p['ahead']['targets_per_episode'], p['side']['targets_per_episode'], p['behind']['targets_per_episode']))"
	$(BIN)/phased-amp render --run $(STEERING) --out runs/pretrained-locomotion.mp4 --seed 1 --no-reference
	@echo "== a short training run on walk ($(RUN_DIR)): about 1.2 M env steps; the shipped policy took 9.8 M =="
	@if [ -f $(RUN_DIR)/summary.json ]; then \
	  echo "$(RUN_DIR) already holds a finished run: evaluating it (rm -r $(RUN_DIR) to train afresh)"; \
	elif ls $(RUN_DIR)/checkpoints/step-*.pt >/dev/null 2>&1; then \
	  $(BIN)/phased-amp train --resume --out $(RUN_DIR); \
	else \
	  $(BIN)/phased-amp train $(RUN_ARGS) --out $(RUN_DIR); \
	fi
	$(BIN)/phased-amp eval --run $(RUN_DIR) > /dev/null
	@$(BIN)/python -c "import json; r = json.load(open('$(RUN_DIR)/eval.json')); print('  short run: fall rate %.2f, episode length %.0f of 300 steps, pose error %.3f (it stays up longer than an untrained policy, about 21 steps, but does not walk yet)' % (r['fall_rate'], r['episode_length_mean'], r['pose_error']))"
	$(BIN)/phased-amp render --run $(RUN_DIR) --out $(RUN_DIR)/walk.mp4 --seconds 4
	@echo "videos: runs/pretrained-walk.mp4 runs/pretrained-locomotion.mp4 $(RUN_DIR)/walk.mp4   curves: $(RUN_DIR)/curves.png   evaluation: $(RUN_DIR)/eval.json, paths from above: $(RUN_DIR)/eval_paths.png"

# Offscreen rendering needs an EGL or OSMesa library: install Debian's when neither is there.
gl:
	@ldconfig -p | grep -q 'libEGL.so.1\|libOSMesa.so' || { \
	  echo "installing Debian's EGL/OSMesa libraries (offscreen rendering)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 >/dev/null; }

# The monitoring tests start a real Prometheus on loopback: install Debian's package when it is missing.
prometheus:
	@command -v prometheus >/dev/null || { \
	  echo "installing Debian's prometheus (needed by the monitoring tests)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends prometheus >/dev/null; }

# The viewer's test (phased-amp play) runs it on a virtual X server and takes screenshots there.
xvfb:
	@command -v Xvfb >/dev/null && command -v xwd >/dev/null && command -v xdotool >/dev/null || { \
	  echo "installing Debian's xvfb, x11-apps and xdotool (needed by the viewer's test)"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends xvfb x11-apps xdotool libgl1-mesa-dri >/dev/null; }

test: $(STAMP) prometheus gl xvfb
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

bench: $(STAMP)
	$(BIN)/python -m benchmarks all --json bench.json

clean:
	rm -rf $(VENV) runs bench.json .pytest_cache

# Where a GPU is: the learner's first update on CUDA against the CPU's (within tolerance), then a few
# training steps with the learner on CUDA and the actors on CPUs.
gpu-check: $(STAMP)
	$(BIN)/python scripts/gpu_check.py --device cuda
