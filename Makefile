# mocap: `make demo` and `make test` set everything up on a fresh machine (Python 3.11+, pip, gcc).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
SOURCES := pyproject.toml setup.py converters/_bvhscan.c

.PHONY: demo test bench clean

# The package, editable, with its C scanner built in place, and its modules compiled once (an
# editable install leaves that to the first import, which redoes it on every start when
# PYTHONDONTWRITEBYTECODE is set).
$(VENV)/.base: $(SOURCES)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip setuptools wheel
	$(PY) -m pip install --quiet -e .
	$(PY) -m compileall -q pipeline converters stages configs > /dev/null
	@touch $@

# Test dependencies: Blender's bpy (about 370 MB) as an independent oracle of every format, and
# the Khronos glTF Validator (npm) for the glTF writer.
GLTF_VALIDATOR := gltf-validator@2.0.0-dev.3.10
$(VENV)/.test: $(VENV)/.base
	$(PY) -m pip install --quiet -e ".[test,oracle]"
	mkdir -p $(VENV)/node && npm install --prefix $(VENV)/node --silent --no-audit --no-fund $(GLTF_VALIDATOR)
	@touch $@

$(VENV)/.bench: $(VENV)/.base
	$(PY) -m pip install --quiet -e ".[bench]"
	@touch $@

demo: $(VENV)/.base
	$(VENV)/bin/mocap demo -o demo-out

test: $(VENV)/.test
	$(PY) -m pytest

bench: $(VENV)/.bench
	$(PY) benchmarks/bvh_read.py
	$(PY) benchmarks/cache_rerun.py
	$(PY) benchmarks/track_speed.py

clean:
	rm -rf $(VENV) build *.egg-info demo-out converters/*.so
