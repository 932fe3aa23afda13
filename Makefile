# MIDA Paint: set-up, tests, packaging, demo and benchmark through the bpy module.
#   make setup   system libraries and .venv (tools/setup.sh; idempotent, offline once done)
#   make test    the test suite
#   make dist    dist/mida_paint-<version>.zip, built and validated by Blender's extension CLI
#   make demo    examples/demo.py (renders into out/)
#   make bench   bench/bench_render.py (needs the bench/requirements.txt peers)
#   make clean   remove dist/, out/ and Python caches (keeps .venv and .cache/)

SHELL       := /bin/bash
VENV        := .venv
PYTHON      := $(VENV)/bin/python
BPY_SCRIPTS := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts
BLENDER_EXT := $(BPY_SCRIPTS)/addons_core/bl_pkg/cli/blender_ext.py
VALID_TAGS  := $(BPY_SCRIPTS)/modules/_bpy_internal/extensions/tags.py
EXT_ID      := $(shell sed -n 's/^id *= *"\(.*\)".*/\1/p' blender_manifest.toml)
VERSION     := $(shell sed -n 's/^version *= *"\(.*\)".*/\1/p' blender_manifest.toml)
ZIP         := dist/$(EXT_ID)-$(VERSION).zip

.PHONY: setup test dist demo bench clean

setup:
	bash tools/setup.sh

test: setup
	$(PYTHON) -m pytest -q tests

dist:
	bash tools/dist.sh

demo: setup
	$(PYTHON) examples/demo.py

bench: setup
	$(PYTHON) -m pip install --disable-pip-version-check -q -r bench/requirements.txt
	$(PYTHON) bench/bench_render.py

clean:
	rm -rf dist out .pytest_cache
	find . -path ./.venv -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +
