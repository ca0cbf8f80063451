# sparkd: `make demo` runs the simulated bench, `make test` the test suite. Both set up .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
DURATION ?=

.PHONY: install lerobot demo demo-local test test-unit test-thorough bench fuzz estops study lint install-service

# The CPU build of torch first, from a named source: a plain `torch` requirement would pull a
# multi-GB CUDA build. A wheel directory on this machine if it has one, else PyTorch's CPU index.
TORCH_WHEELS ?= /opt/wheels
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu
TORCH_SOURCE := $(if $(wildcard $(TORCH_WHEELS)/torch-2.13.0+cpu-*.whl),--find-links $(TORCH_WHEELS),--index-url $(TORCH_INDEX))

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet $(TORCH_SOURCE) torch==2.13.0
	$(PY) -m pip install --quiet -e ".[test,bench]"
	touch $(STAMP)

install: $(STAMP)

# LeRobot's own dataset reader, for the tests that open a recording with it: lerobot 0.4.4 (the
# newest for Python 3.11) without its dependencies (they would pull a CUDA torch and its training
# stack), torchvision and torchcodec at the versions that work beside the CPU torch, then what
# its dataset code imports, each pinned so that pip keeps torch. Recipe: docs/recording.md.
LEROBOT_STAMP := $(VENV)/.lerobot-stamp
$(LEROBOT_STAMP): $(STAMP)
	$(PY) -m pip install --quiet --no-deps lerobot==0.4.4 torchvision==0.28.0 torchcodec==0.13.0
	$(PY) -m pip install --quiet torch==2.13.0 "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" \
		"accelerate>=1.10,<2" "packaging>=24.2,<26" pillow
	touch $(LEROBOT_STAMP)

lerobot: $(LEROBOT_STAMP)

# The simulated robot in remote-fgc with the chess task on the table: open the printed URL, take
# the operator role, drive the arms with the page's virtual leader and run trials from its panel.
demo: system-demo install
	$(VENV)/bin/sparkd run --mode remote-fgc --backend sim --clock real --status --task chess \
		$(if $(DURATION),--duration $(DURATION))

# The local mode with the scripted demo leader, no browser needed.
demo-local: system-demo install
	$(VENV)/bin/sparkd run --mode local --backend sim --clock real --leader scripted:demo --status \
		$(if $(DURATION),--duration $(DURATION))

# The lint first (`make lint`), then the whole suite.
test: system-test install lerobot lint
	$(VENV)/bin/pytest -q -rs

# sparkd as a systemd service on this PC (as root): the unit for CONFIG (default the lab's
# example setup), then `systemctl daemon-reload && systemctl enable --now sparkd`. MODE=local
# needs LEADER, the SPARK arms the service follows (e.g. LEADER=serial); the remote modes take none.
# docs/service.md says what the unit does.
CONFIG ?= sparkd/configs/lab.example.toml
MODE ?= local
LEADER ?=
UNIT_DIR ?= /etc/systemd/system
install-service: install
	$(VENV)/bin/sparkd service install --config $(CONFIG) --mode $(MODE) \
		$(if $(LEADER),--leader $(LEADER)) --unit-dir $(UNIT_DIR)

# The fast inner loop: no browser, TURN server, emulated UR controllers, gcc, LeRobot, systemd or
# Prometheus tools, slow or
# real-time tests (so only the demo's system packages: Mesa's EGL for the scene camera).
test-unit: system-demo install
	$(VENV)/bin/pytest -q -m "not browser and not turn and not ur and not firmware and not slow and not realtime and not lerobot and not systemd and not promtool"

# Every property test with ten times its examples (tests/support/examples.py): several times
# as long as `make test`.
test-thorough: system-test install lerobot lint
	HYPOTHESIS_PROFILE=thorough $(VENV)/bin/pytest -q -rs

# Debian packages the job needs (scripts/system-packages): installed as root, else named.
system-%:
	scripts/system-packages $*

bench: system-test install
	$(VENV)/bin/sparkd bench control --duration 10 --out bench

# 10⁶ generated inputs through the decoders, the guard and /offer: fuzz.* in bench/results.json.
fuzz: install
	$(VENV)/bin/sparkd bench fuzz --out bench

# The force controller's e-stop evidence: bench/estops.{json,md,png} (several minutes).
estops: install
	$(VENV)/bin/sparkd bench estops --trials 10 --out bench

# The seed's mode comparison with the simulated operator (docs/study.md): every task × mode ×
# TRIALS trials on the simulated clock, into bench/study/ (trials.jsonl, study.md, study.png),
# its figures into bench/results.json (study.*). About 45 minutes on 2 cores.
TRIALS ?= 10
study: system-demo install
	$(VENV)/bin/sparkd study --tasks chess,handover,markers --trials $(TRIALS) --out bench/study \
		--results bench/results.json

# ruff's lint and format checks, and the import contracts ([tool.importlinter] in pyproject.toml).
lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports
