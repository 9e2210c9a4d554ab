# Set-up and everyday tasks. `make install demo` sets everything up; `make test` runs the tests; `make docs` builds
# the documentation site into site/.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python

.PHONY: install install-yolo test test-slow test-all test-yolo lint bench demo docs clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	# --profile realtime's MediaPipe (Apache-2.0): the last wheel that bundles its models, without its own
	# requirements (opencv-contrib-python beside our opencv-python-headless, and an unpinned protobuf: 7.x breaks
	# it); the [mediapipe] extra pins the protobuf it and Ray both run on. See docs/perception.md.
	$(PY) -m pip install --quiet --no-deps 'mediapipe==0.10.21'
	touch $@

# --profile yolo's models (AGPL-3.0, optional, not installed by `install`): without its dependencies, which would
# add opencv-python beside opencv-python-headless (both are `cv2`); see docs/perception.md
install-yolo: install
	$(PY) -m pip install --quiet --no-deps 'ultralytics==8.4.190'

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m slow

# Both halves, as CI runs them (it adds `make docs` and `make test-yolo`).
test-all: test test-slow

# --profile yolo's tests, which `make test` skips while ultralytics is not installed (a weights file read as data
# among them): with it installed
test-yolo: install-yolo
	$(PY) -m pytest -q tests/test_realtime.py

lint: install
	$(VENV)/bin/ruff check handover_cli tests benchmarks
	$(VENV)/bin/ruff format --check handover_cli tests benchmarks

bench: install
	$(PY) benchmarks/extract_speed.py
	$(PY) benchmarks/eval_speed.py

demo: install
	$(PY) -m handover_cli.dev.demo demo

# --strict: a broken link or anchor fails the build; the reference pages are generated (docs/hooks.py).
docs: install
	$(PY) -m mkdocs build --strict --site-dir site

clean:
	rm -rf demo site .pytest_cache .ruff_cache
