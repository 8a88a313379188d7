# tocsd_ros: set up, run and test.
#
#   make setup   create/complete .venv (idempotent; a no-op run takes seconds)
#   make plan    plan the handrails scenario (seed 1) into out/handrails
#   make test    run the test suite (experiment-marked tests are skipped)
#   make lock    regenerate requirements.lock from the current .venv
#
# Every ROS 2 process started from here discovers peers on localhost only and uses
# its own ROS_DOMAIN_ID (set ROS_DOMAIN_ID yourself to choose one).

SHELL        := /bin/bash
.SHELLFLAGS  := -eu -o pipefail -c
.DEFAULT_GOAL := help

PYTHON       ?= python3.11
VENV         ?= .venv
ROOT         := $(abspath .)
VENV_ABS     := $(abspath $(VENV))
PY           := $(VENV_ABS)/bin/python
LOCK         := requirements.lock
BUILD_DIR    := $(ROOT)/build
# Interface packages built into the venv, in dependency order: tf2_msgs (the standard TFMessage, for
# /tf; no registry carries a wheel of it), then the project's own tocsd_msgs.
MSG_PKGS     := tf2_msgs tocsd_msgs
PYTEST_ARGS  ?=

# Stamps are keyed on content, so editing the lock or an interface file re-runs
# exactly the steps that depend on it, and nothing else.
sha = sha256sum | cut -c1-16
LOCK_KEY  := $(shell cat $(LOCK) | $(sha))
MSG_KEY   := $(shell { echo $(LOCK_KEY); find msg_defs -type f ! -name '*~' | LC_ALL=C sort | xargs sha256sum; } | $(sha))
PKG_KEY   := $(shell { echo $(LOCK_KEY); cat setup.py setup.cfg package.xml; } | $(sha))

STAMP_VENV := $(VENV_ABS)/bin/python
STAMP_DEPS := $(VENV_ABS)/.stamp-deps-$(LOCK_KEY)
STAMP_MSGS := $(VENV_ABS)/.stamp-msgs-$(MSG_KEY)
STAMP_PKG  := $(VENV_ABS)/.stamp-pkg-$(PKG_KEY)
STAMP_CHROMIUM := $(VENV_ABS)/.stamp-chromium

# Network discipline for everything ROS-related started by these targets.
ROS_ENV = ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_STATIC_PEERS= \
          ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-$$(( $$$$ % 101 + 1 ))}

.PHONY: help setup plan test lock clean-build

help:
	@sed -n '3,7p' Makefile | sed 's/^# *//'

setup: $(STAMP_DEPS) $(STAMP_MSGS) $(STAMP_PKG) $(STAMP_CHROMIUM)
	@echo "setup: $(VENV) is ready"

# Headless Chromium loads the HTML animation in test/test_figures.py (the test skips without it, and
# .ci/run fails on any skip).
# Not being able to install it (no root) only warns; the stamp is then not written, so setup retries.
$(STAMP_CHROMIUM): | $(STAMP_VENV)
	@if command -v chromium >/dev/null; then touch $@; \
	elif [ "$$(id -u)" = 0 ] && apt-get update && apt-get install -y --no-install-recommends chromium; then \
	  touch $@; \
	else echo "setup: warning: chromium not installed (apt-get install chromium as root); the HTML test will be skipped and .ci/run fails on that skip"; fi

$(STAMP_VENV):
	$(PYTHON) -m venv $(VENV_ABS)

$(STAMP_DEPS): $(LOCK) | $(STAMP_VENV)
	@echo ">> installing pinned packages from $(LOCK)"
	$(PY) -m pip install --quiet "$$(grep -E '^pip==' $(LOCK))"
	$(PY) -m pip install --quiet -r $(LOCK)
	@echo ">> rewriting /opt/python/cp311-cp311 paths in $(VENV)/share/**/*.cmake"
	$(PY) tocsd_ros/devtools/fix_cmake_prefix.py $(VENV_ABS)
	rm -f $(VENV_ABS)/.stamp-deps-*
	touch $@

$(STAMP_MSGS): $(STAMP_DEPS)
	mkdir -p $(BUILD_DIR)
	export AMENT_PREFIX_PATH=$(VENV_ABS) PATH=$(VENV_ABS)/bin:$$PATH; \
	for pkg in $(MSG_PKGS); do \
	  echo ">> building $$pkg into $(VENV) (CMake, build dir build/$$pkg)"; \
	  rm -rf $(BUILD_DIR)/$$pkg; \
	  cmake -S msg_defs/$$pkg -B $(BUILD_DIR)/$$pkg \
	    -DCMAKE_BUILD_TYPE=Release \
	    -DCMAKE_INSTALL_PREFIX=$(VENV_ABS) -DCMAKE_PREFIX_PATH=$(VENV_ABS) \
	    -DBUILD_TESTING=OFF -DPython3_EXECUTABLE=$(PY) > $(BUILD_DIR)/$$pkg.configure.log 2>&1 \
	    || { tail -n 40 $(BUILD_DIR)/$$pkg.configure.log; exit 1; }; \
	  cmake --build $(BUILD_DIR)/$$pkg -j $$(nproc) > $(BUILD_DIR)/$$pkg.build.log 2>&1 \
	    || { tail -n 40 $(BUILD_DIR)/$$pkg.build.log; exit 1; }; \
	  cmake --install $(BUILD_DIR)/$$pkg > $(BUILD_DIR)/$$pkg.install.log 2>&1 \
	    || { tail -n 40 $(BUILD_DIR)/$$pkg.install.log; exit 1; }; \
	done
	env -i HOME="$$HOME" $(PY) -c 'import tf2_msgs.msg, tocsd_msgs.msg, tocsd_msgs.srv, tocsd_msgs.action'
	rm -f $(VENV_ABS)/.stamp-msgs-*
	touch $@

$(STAMP_PKG): $(STAMP_DEPS) setup.py setup.cfg package.xml
	@echo ">> installing tocsd_ros (editable) into $(VENV)"
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	test -x $(VENV_ABS)/bin/tocsd
	rm -f $(VENV_ABS)/.stamp-pkg-*
	touch $@

plan: setup
	$(ROS_ENV) $(VENV_ABS)/bin/tocsd plan --scenario handrails --seed 1 --out out/handrails

test: setup
	$(ROS_ENV) OMP_NUM_THREADS=1 $(PY) -m pytest -q -rs $(PYTEST_ARGS)

lock:
	$(PY) tocsd_ros/devtools/make_lock.py $(LOCK)

clean-build:
	rm -rf $(BUILD_DIR)
