# SPDX-License-Identifier: GPL-3.0-or-later
# `make demo`:     set up .venv (bpy 5.0, numpy, scipy) and run the built-in example into out/.
# `make test`:     set up both Blender lanes and run everything: ruff, the extension zips
#                  (build), every test on Blender 5.0, and on 4.2 LTS the tests that need Blender
#                  (both lanes install this platform's zip; NumPy-only tests run once).
# `make test-fast`: the tests that need neither Blender nor ../shared/data, in well under a minute.
# `make build`:    the extension zips, one per platform, SciPy bundled, into build/.
# `make pictures`: regenerate the README's pictures in docs/pictures/.

PYTHON ?= python3
VENV50 := .venv
VENV42 := .venv-blender42
PYTEST_ARGS ?= -q

.PHONY: demo test test-fast test50 test42 test-zip lint build pictures venv venv42 clean

$(VENV50)/.installed: requirements/blender50.txt
	@echo "--- setting up $(VENV50): Blender 5.0 (bpy), numpy, SciPy, pytest, ruff"
	$(PYTHON) scripts/check_python.py
	$(PYTHON) -m venv $(VENV50)
	$(VENV50)/bin/pip install -q --upgrade pip
	$(VENV50)/bin/pip install -q -r requirements/blender50.txt
	touch $@

$(VENV42)/.installed: requirements/blender42.txt
	@echo "--- setting up $(VENV42): Blender 4.2 LTS (bpy), numpy, SciPy, pytest"
	$(PYTHON) scripts/check_python.py
	$(PYTHON) -m venv $(VENV42)
	$(VENV42)/bin/pip install -q --upgrade pip
	$(VENV42)/bin/pip install -q -r requirements/blender42.txt
	touch $@

venv: $(VENV50)/.installed
venv42: $(VENV42)/.installed

demo: venv
	$(VENV50)/bin/python scripts/run_demo.py --output out

lint: venv
	@echo "--- ruff"
	$(VENV50)/bin/ruff check .
	$(VENV50)/bin/ruff format --check .

# Downloads the SciPy wheels once (into wheels/, git-ignored; later builds reuse them without the
# network) and runs Blender's own builder. `make build OFFLINE=1` never downloads.
build: venv
	@echo "--- extension zips (SciPy wheels for four platforms, Blender's builder)"
	$(VENV50)/bin/python scripts/build_extension.py $(if $(OFFLINE),--offline)

# The 5.0 lane runs every test, tests/test_zip_install.py included (it needs `build`); the 4.2
# lane only those marked `blender`, since the others never touch bpy and would run the same twice.
# scripts/run_pytest.py is pytest without Python's shutdown, where the bpy 4.2 module crashes.
test50: venv
	@echo "--- pytest on Blender 5.0"
	$(VENV50)/bin/python scripts/run_pytest.py $(PYTEST_ARGS)

# Tests that need Blender carry the `blender` marker, those on the real meshes (../shared/data)
# and other long ones `slow`.
test-fast: venv
	$(VENV50)/bin/python scripts/run_pytest.py $(PYTEST_ARGS) -m "not blender and not slow"

test42: venv42
	@echo "--- pytest on Blender 4.2 LTS"
	$(VENV42)/bin/python scripts/run_pytest.py $(PYTEST_ARGS) -m blender

test-zip: build venv42
	$(VENV50)/bin/python scripts/run_pytest.py $(PYTEST_ARGS) tests/test_zip_install.py
	$(VENV42)/bin/python scripts/run_pytest.py $(PYTEST_ARGS) tests/test_zip_install.py

# The two lanes run at once, a core each (each is mostly one process waiting on Blender); their
# outputs are printed lane by lane.
test: lint build venv42
	$(MAKE) --no-print-directory --output-sync=target -j2 test50 test42

pictures: venv
	$(VENV50)/bin/python scripts/make_pictures.py

clean:
	rm -rf $(VENV50) $(VENV42) build out

# `make flamenco`: Flamenco's Manager and Worker (Blender's render-farm manager; docs/farm.md),
# built with Go from ../shared/vendor/flamenco/ into ~/.cache/stretch-transfer/flamenco-3.9-beta1
# (rebuilt only when missing). tests/test_flamenco_farm.py builds them the same way itself.
.PHONY: flamenco
flamenco:
	$(PYTHON) scripts/build_flamenco.py
