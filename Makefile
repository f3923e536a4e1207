# Two entry points: `make run` (the main job on defaults) and `make test` (the whole suite).
# Both create .venv on first use and reinstall when pyproject.toml changes.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP_FLAGS ?= --quiet --disable-pip-version-check --no-warn-script-location

.PHONY: run test lint install clean

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install $(PIP_FLAGS) -e '.[dev]'
	$(PY) -c 'import rclpy, pybullet, torch, mcap_ros2' 
	touch $@

install: $(VENV)/.installed

STAMP := $(shell date +%Y%m%d-%H%M%S)

# The quick curriculum, then the shipped agent driving one evaluation lap through the
# graph (bag and chase-view GIF under runs/drive-$(STAMP)/ and bags/drive-$(STAMP)/).
run: install
	$(VENV)/bin/curla train --preset quick --run quick-$(STAMP)
	$(VENV)/bin/curla drive --agent pretrained --laps 1 --gif --gif-start 40 \
		--out runs/drive-$(STAMP) \
		--bag bags/drive-$(STAMP)

test: install
	$(PY) -m ruff check .
	$(PY) -m pytest -q

lint: install
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) .pytest_cache
