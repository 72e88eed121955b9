# Every target is self-sufficient on a fresh machine: it runs `setup` first (idempotent).
PY_SYS    ?= python3
VENV      := .venv
PY        := $(VENV)/bin/python
PROFILE   ?= quick
SUITE     ?= suites/quick_push.yaml
GRID      ?= suites/ablations/arps.yaml
RESULTS   ?= results
SEEDS     ?=
STAMP     := $(VENV)/.installed
# LeRobot's own environment (docs/policies.md, "LeRobot"): not part of `setup` or `test`.
LEROBOT_VENV  := .venv-lerobot
LEROBOT_STAMP := $(LEROBOT_VENV)/.installed

.PHONY: setup setup-system test test-slow lint ablation-table bench clean lerobot-env

setup: setup-system $(STAMP)

setup-system:
	bash scripts/setup_system.sh

$(STAMP): pyproject.toml
	test -x $(PY) || $(PY_SYS) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

lint: setup
	$(VENV)/bin/ruff check bench models tests examples

ablation-table: setup
	$(VENV)/bin/perturbation-suite run $(GRID) --profile $(PROFILE) --suite $(SUITE) --results $(RESULTS) \
	  $(if $(SEEDS),--seeds $(SEEDS))
	$(VENV)/bin/perturbation-suite table --results $(RESULTS) --out $(RESULTS) --reference

bench: setup
	$(VENV)/bin/perturbation-suite benchmark all

lerobot-env: $(LEROBOT_STAMP)

$(LEROBOT_STAMP): requirements/lerobot.txt
	test -x $(LEROBOT_VENV)/bin/python || $(PY_SYS) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/python -m pip install -q --upgrade pip
	$(LEROBOT_VENV)/bin/python -m pip install -q -r requirements/lerobot.txt
	touch $(LEROBOT_STAMP)

clean:
	rm -rf $(VENV) *.egg-info
