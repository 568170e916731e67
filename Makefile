# Entry points: `make demo` (the main job) and `make test` (the whole suite, what CI runs).
#
# Both install from the committed, hash-checked locks in deploy/locks/ into .venv, so a
# fresh machine gets exactly the versions the suite was last run with:
#   deploy/locks/uavnav.txt     the whole environment (extras train, test, rllib; the CPU
#                               build of torch 2.13.0; setuptools + wheel to build uavnav)
#   deploy/locks/demo.txt       the part the demo needs (no torch, ray, SB3 or gymnasium),
#                               same versions as uavnav.txt
#   deploy/locks/companion.txt  the companion extra, resolved for every platform and
#                               Python >= 3.11 (deploy/install.sh uses it)
# `make lock` regenerates them after a dependency change in pyproject.toml (existing pins are
# kept where still allowed); `make lock-upgrade` moves every pin to the newest allowed
# release; `make test-latest` tries the newest allowed releases without a lock first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
LOCKS := deploy/locks
LOCK := $(LOCKS)/uavnav.txt
DEMO_LOCK := $(LOCKS)/demo.txt
COMPANION_LOCK := $(LOCKS)/companion.txt
STAMP := $(VENV)/.installed
DEMO_STAMP := $(VENV)/.installed-demo
# The lock tools, pinned; they live in their own venv.
LOCK_VENV := .venv-lock
LOCK_TOOLS := pip-tools==7.7.0 uv==0.13.15
LATEST_VENV := .venv-latest

.PHONY: demo test lint bench clean system-deps lock lock-upgrade test-latest

# deploy/locks/install.sh: venv, torch first where the lock pins it (the CPU build), the
# rest hash-checked, then uavnav itself (editable); it prints each step.
$(STAMP): $(LOCK) pyproject.toml $(LOCKS)/install.sh
	bash $(LOCKS)/install.sh $(LOCK) $(VENV) $(PY)
	touch $(STAMP) $(DEMO_STAMP)

$(DEMO_STAMP): $(DEMO_LOCK) pyproject.toml $(LOCKS)/install.sh
	bash $(LOCKS)/install.sh $(DEMO_LOCK) $(VENV) $(PY)
	touch $(DEMO_STAMP)

demo: $(DEMO_STAMP)
	$(BIN)/uavnav demo

# tests/deploy verifies the systemd unit with Debian's systemd-analyze; install it when
# missing and we may (root with apt), otherwise say how.
system-deps:
	@command -v systemd-analyze >/dev/null || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "==> systemd (systemd-analyze) from apt for tests/deploy"; \
	    apt-get update -qq && apt-get install -y -qq --no-install-recommends systemd >/dev/null; \
	  else echo "note: install systemd (systemd-analyze) for tests/deploy"; fi; }

test: $(STAMP) system-deps
	$(BIN)/ruff check simvehicle autonomy training tests bench deploy
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check simvehicle autonomy training tests bench deploy

bench: $(STAMP)
	$(BIN)/python bench/sim.py --json

# ---------------------------------------------------------------------------- locks
$(LOCK_VENV)/.installed:
	@echo "==> lock tools ($(LOCK_TOOLS)) in $(LOCK_VENV)"
	@test -x $(LOCK_VENV)/bin/python || $(PY) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install -q --disable-pip-version-check $(LOCK_TOOLS)
	touch $@

# pip-compile resolves with pip's own view of the indexes, the CPU build of torch included
# (see docs/install.md); uv resolves the companion lock for every platform at once.
lock: $(LOCK_VENV)/.installed
	@echo "==> $(LOCK): extras train, test, rllib + build tools"
	CUSTOM_COMPILE_COMMAND="make lock" $(LOCK_VENV)/bin/pip-compile -q $(UPGRADE) \
	    --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url \
	    --no-emit-find-links --all-build-deps --extra train --extra test --extra rllib \
	    -o $(LOCK) pyproject.toml
	@echo "==> $(DEMO_LOCK): what the demo needs, at the versions of $(LOCK)"
	CUSTOM_COMPILE_COMMAND="make lock" $(LOCK_VENV)/bin/pip-compile -q --upgrade \
	    --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url \
	    --no-emit-find-links --all-build-deps -c $(LOCK) -o $(DEMO_LOCK) pyproject.toml
	@echo "==> $(COMPANION_LOCK): the companion extra, every platform, Python >= 3.11"
	printf 'setuptools>=68\nwheel\n' | UV_CUSTOM_COMPILE_COMMAND="make lock" \
	    $(LOCK_VENV)/bin/uv pip compile -q $(if $(UPGRADE),--upgrade) --universal \
	    --python-version 3.11 --generate-hashes --extra companion -o $(COMPANION_LOCK) \
	    pyproject.toml -
	$(LOCK_VENV)/bin/python $(LOCKS)/check.py pyproject

lock-upgrade:
	$(MAKE) lock UPGRADE=--upgrade

# Not in CI: the newest releases pyproject.toml allows, no lock, in their own venv. Green
# here means `make lock-upgrade` is safe to commit; the version changes are printed first.
test-latest: system-deps
	@echo "==> $(LATEST_VENV): newest allowed releases (no lock)"
	@test -x $(LATEST_VENV)/bin/python || $(PY) -m venv $(LATEST_VENV)
	$(LATEST_VENV)/bin/python -m pip install --disable-pip-version-check --progress-bar off \
	    --upgrade pip
	$(LATEST_VENV)/bin/python -m pip install --progress-bar off torch==2.13.0
	$(LATEST_VENV)/bin/python -m pip install --progress-bar off --upgrade \
	    --upgrade-strategy eager -e '.[train,test,rllib]'
	@echo "==> versions that differ from $(LOCK)"
	-$(LATEST_VENV)/bin/python $(LOCKS)/check.py installed --lock $(LOCK)
	UAVNAV_UNLOCKED=1 $(LATEST_VENV)/bin/python -m pytest

clean:
	rm -rf $(VENV) $(LOCK_VENV) $(LATEST_VENV) build *.egg-info
