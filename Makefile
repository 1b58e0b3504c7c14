# mocap: `make demo` and `make test` set everything up on a fresh machine (Python 3.11+, pip, gcc).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
SOURCES := pyproject.toml setup.py converters/_bvhscan.c

.PHONY: demo test lint bench clean

# Debian packages: Mesa's EGL for the preview's headless rendering, Chromium and its driver for the
# tests that open the HTML reports. Installed when missing (as root, or through sudo); on a system
# without apt, install the equivalents yourself.
SYSTEM_RENDER := libegl1 libegl-mesa0 libgl1-mesa-dri
SYSTEM_TEST   := $(SYSTEM_RENDER) chromium chromium-driver assimp-utils
define system_packages
	@if command -v dpkg >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then \
	  missing=$$(for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then \
	    echo "installing Debian packages:" $$missing; \
	    if [ "$$(id -u)" = 0 ]; then sudo=; else sudo=sudo; fi; \
	    $$sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y -qq --no-install-recommends $$missing > /dev/null; \
	  fi; \
	else echo "not a Debian system: install EGL (Mesa) and, for the tests, Chromium and ChromeDriver yourself"; fi
endef

# The package, editable, with its C scanner built in place, and its modules compiled once (an
# editable install leaves that to the first import, which redoes it on every start when
# PYTHONDONTWRITEBYTECODE is set).
$(VENV)/.base: $(SOURCES)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e .
	$(PY) -m compileall -q pipeline converters stages configs > /dev/null
	@touch $@

# Test dependencies: Blender's bpy (about 370 MB) as an independent oracle of every format, the
# Khronos glTF Validator (npm) for the glTF writer, and for the FBX writer the readers studios use:
# Autodesk's FBX SDK as linked into FBX2glTF (npm, which ships the binary) and assimp (Debian).
GLTF_VALIDATOR := gltf-validator@2.0.0-dev.3.10
FBX2GLTF       := fbx2gltf@0.9.7
$(VENV)/.test: $(VENV)/.base Makefile
	$(call system_packages,$(SYSTEM_TEST))
	$(PY) -m pip install --quiet -e ".[test,oracle]"
	mkdir -p $(VENV)/node && npm install --prefix $(VENV)/node --silent --no-audit --no-fund $(GLTF_VALIDATOR) $(FBX2GLTF)
	chmod +x $(VENV)/node/node_modules/fbx2gltf/bin/Linux/FBX2glTF
	@touch $@

# Lint: ruff (the rule set in pyproject.toml) and mypy, strict on pipeline/, on a view of the
# package as installed (build/typecheck/mocap: symlinks to the top-level folders the package
# maps; the editable install's import hook is invisible to static checkers). In the tests'
# environment: numpy's type stubs differ between 1.26 (which bpy pins) and 2.
$(VENV)/.lint: $(VENV)/.test
	$(PY) -m pip install --quiet -e ".[lint]"
	@touch $@

lint: $(VENV)/.lint
	$(PY) -m ruff check .
	mkdir -p build/typecheck/mocap
	for d in pipeline converters stages configs; do ln -sfn ../../../$$d build/typecheck/mocap/$$d; done
	cd build/typecheck && ../../$(PY) -m mypy --config-file ../../pyproject.toml --strict -p mocap.pipeline
	cd build/typecheck && ../../$(PY) -m mypy --config-file ../../pyproject.toml -p mocap.converters -p mocap.stages

$(VENV)/.bench: $(VENV)/.render
	$(PY) -m pip install --quiet -e ".[bench]"
	@touch $@

$(VENV)/.render: $(VENV)/.base
	$(call system_packages,$(SYSTEM_RENDER))
	@touch $@

demo: $(VENV)/.render
	$(VENV)/bin/mocap demo -o demo-out --preview

test: $(VENV)/.test
	$(PY) -m pytest

bench: $(VENV)/.bench
	$(PY) benchmarks/bvh_read.py
	$(PY) benchmarks/cache_rerun.py
	$(PY) benchmarks/track_speed.py
	$(PY) benchmarks/preview_speed.py
	$(PY) benchmarks/retarget_speed.py

clean:
	rm -rf $(VENV) build *.egg-info demo-out converters/*.so
