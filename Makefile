# Two entry points from a fresh clone (see README): `make demo` (the main job) and `make test`.
# Both create .venv and install what they need on first use.

VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONHASHSEED = 0

.PHONY: install sysdeps test lint demo bench clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU wheel first: an unpinned torch would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: sysdeps $(STAMP)

# Headless rendering needs Mesa's EGL (present on the reference image); install it where missing.
# pyrealsense2 (the camera service's RealSense source and its tests) loads libusb-1.0 at import.
sysdeps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1'; then \
	  echo "installing Mesa EGL for headless MuJoCo rendering"; \
	  apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1; \
	fi
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then \
	  echo "installing libusb-1.0 for pyrealsense2"; \
	  apt-get update -qq && apt-get install -y -qq libusb-1.0-0; \
	fi

lint: install
	$(VENV)/bin/ruff check .

test: install lint
	$(VENV)/bin/pytest -q

demo: install
	$(VENV)/bin/ezreal demo --seed 1 --scenario open --out out/demo

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
