# Two entry points: `make demo` (the main job) and `make test` (the whole suite).
# Both create .venv in the repo root on first use. torch is installed first as
# torch==2.13.0 so that nothing pulls a CUDA build. The rllib extra is part of the
# environment so the RLlib backend's tests run too (ray pins gymnasium 1.2.2).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean system-deps

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[train,test,rllib]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/uavnav demo

# tests/deploy verifies the systemd unit with Debian's systemd-analyze; install it when
# missing and we may (root with apt), otherwise say how.
system-deps:
	@command -v systemd-analyze >/dev/null || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && apt-get install -y -qq --no-install-recommends systemd >/dev/null; \
	  else echo "note: install systemd (systemd-analyze) for tests/deploy"; fi; }

test: $(STAMP) system-deps
	$(BIN)/ruff check simvehicle autonomy training tests bench
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check simvehicle autonomy training tests bench

bench: $(STAMP)
	$(BIN)/python bench/sim.py --json

clean:
	rm -rf $(VENV) build *.egg-info
