# occlusar — make setup | make test | make demo | make bench
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
APT_PACKAGES := libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libgles2 libgomp1
export PYOPENGL_PLATFORM := egl

.PHONY: setup system-deps venv test test-fast demo bench clean

setup: system-deps $(VENV)/.installed

# Installs the Debian libraries open3d and offscreen EGL rendering need, only when missing.
system-deps:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || python3.11 -m venv $(VENV) 2>/dev/null || python3 -m venv $(VENV) || { \
	  echo "python venv support missing: installing python3-venv"; rm -rf $(VENV); \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq python3-venv && python3 -m venv $(VENV); }
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

test: setup
	$(PY) -m pytest -q tests

test-fast: setup
	$(PY) -m pytest -q -m "not slow" tests

demo: setup
	$(VENV)/bin/occlusar demo data/ -w demo_workspace

bench: setup
	$(PY) -m occlusar.bench.run --out bench_results

clean:
	rm -rf demo_workspace bench_results
