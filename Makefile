# jaxprior — every target creates .venv itself when it is missing (or when pyproject/constraints change).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
JP     := $(VENV)/bin/jaxprior
STAMP  := $(VENV)/.installed
export PYTHONUNBUFFERED := 1

.DEFAULT_GOAL := help
.PHONY: help setup test test-fast demo train-ppo train-reward train-dart train-stride train-stride-adapt bench clean

help: ## show this help
	@echo "jaxprior — make targets (each one sets up .venv first if needed):"
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-18s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml constraints.txt requirements-jaxenvs.txt
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "jaxprior needs Python >= 3.11, found " + sys.version.split()[0]'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@# uv (from PyPI) installs in ~15 s where pip takes ~2 min; pip is the fallback when uv cannot be had
	$(PY) -m pip install -q --disable-pip-version-check -c constraints.txt uv && $(VENV)/bin/uv pip install -q --python $(PY) \
	  -c constraints.txt -e '.[dev]' || $(PY) -m pip install -q --disable-pip-version-check -c constraints.txt -e '.[dev]'
	@# the JAX-native pixel games (jaxprior/envs/minatar.py): gymnax declares gymnasium<1.4, the project needs 1.4.0
	@# (gymnax imports gymnasium only for its space conversions), so it is installed without its declared deps
	$(VENV)/bin/uv pip install -q --python $(PY) --no-deps -r requirements-jaxenvs.txt || \
	  $(PY) -m pip install -q --disable-pip-version-check --no-deps -r requirements-jaxenvs.txt
	@touch $@

setup: $(STAMP) ## create .venv and install jaxprior (editable) with its `jaxprior` command
	@echo "ready: $(JP)"

test: $(STAMP) ## run the CPU test suite (2 pytest workers, one per core; about 8.5 minutes on an idle 2-core machine with the install)
	$(PY) -m pytest -q -n 2 --dist loadfile

test-fast: $(STAMP) ## the test suite without the learning tests marked slow
	$(PY) -m pytest -q -n 2 --dist loadfile -m "not slow"

demo: $(STAMP) ## every part at its smallest honest size (core PPO/VQ/KV cache, then ch. 2, 3, 4); report in runs/demo/ (again: ARGS=--force, or ARGS=--resume after Ctrl-C)
	$(JP) demo --out runs/demo $(ARGS)

train-ppo: $(STAMP) ## core PPO on Brax inverted_pendulum (PRESET=cpu|gpu, ARGS="key=value ...")
	$(JP) ppo train --preset $(or $(PRESET),cpu) --run-dir runs/ppo $(ARGS)

train-reward: $(STAMP) ## thesis ch. 2: dataset -> priors -> 4 reward settings -> Table 2.6 in runs/reward/ (PRESET=cpu|medium|paper-literal|paper)
	$(JP) reward train --preset $(or $(PRESET),cpu) --run-dir runs/reward $(ARGS)

train-dart: $(STAMP) ## thesis ch. 3 DART on Atari 100k, Crafter or MinAtar: tokenizer, world model, imagination in runs/dart-GAME/ (GAME=Pong|...|Crafter|MinAtar-Breakout, PRESET=cpu|paper|minatar)
	$(JP) dart train --preset $(or $(PRESET),cpu) --game $(or $(GAME),Pong) --run-dir runs/dart-$(or $(GAME),Pong) $(ARGS)

train-stride: $(STAMP) ## thesis ch. 4 STRIDE: curriculum + baselines + analyses in runs/stride/ (PRESET=cpu|paper, ORDER=1|2)
	$(JP) stride train --preset $(or $(PRESET),cpu) $(if $(ORDER),--order $(ORDER)) --run-dir runs/stride $(ARGS)

train-stride-adapt: $(STAMP) ## thesis Table 4.2: Aim + Run base adapted to Aim + Crouch / Aim + Walk by STRIDE, AMP, fine-tuned MLP, Composite Motion in runs/stride_adapt/ (PRESET=cpu|paper)
	$(JP) stride adapt --preset $(or $(PRESET),cpu) --run-dir runs/stride_adapt methods=stride,amp_scratch,finetune,composite_motion $(ARGS)

bench: $(STAMP) ## run benchmarks/ (JSON results in benchmarks/results/)
	$(PY) -m benchmarks.run

clean: ## remove runs/ and caches (keeps .venv)
	rm -rf runs .pytest_cache
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
