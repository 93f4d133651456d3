# Two commands from a fresh machine: `make demo` and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
DEMO    := demo
WORKERS ?= 2

.PHONY: demo test lint bench bench-compare clean venv

# PYTHONWARNINGS=ignore: setuptools' editable install prints a boxed notice about folders
# named like the package; here they are the package, so it would say nothing
$(BIN)/.installed: requirements-torch.txt requirements.txt requirements-dev.txt pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip setuptools
	$(BIN)/pip install -q -r requirements-torch.txt
	$(BIN)/pip install -q -r requirements.txt -r requirements-dev.txt
	PYTHONWARNINGS=ignore $(BIN)/pip install -q --no-deps --no-build-isolation -e .
	touch $@

venv: $(BIN)/.installed

PORT    ?= 7860
# The main job on the embedded demo archive: generate it (once), run every stage, report,
# export AMOS Patches (with pictures in demo/export/sheets), queue HardNet's training on them
# (~10 CPU minutes, run by the app's job worker: curves, SIFT baseline and loss heatmaps fill in
# the Train tab as it goes), then open the app on the demo store at once (Ctrl-C stops both;
# a later `make demo` reuses the finished run, or resumes the queued one).
demo: venv
	test -f $(DEMO)/archive/truth.json || $(BIN)/amos-curator synth $(DEMO)/archive --workers $(WORKERS)
	$(BIN)/amos-curator run-all $(DEMO)/archive --db $(DEMO)/store.db --workers $(WORKERS) \
		--truth $(DEMO)/archive/truth.json --sheet $(DEMO)/selection.png
	$(BIN)/amos-curator export --db $(DEMO)/store.db --out $(DEMO)/export --overwrite \
		--preset demo  # curator/stages/presets/export-demo.json says why these settings
	test -f $(DEMO)/real_pairs.pt || $(BIN)/amos-curator real-pairs $(DEMO)/real_pairs.pt
	$(BIN)/amos-curator train --db $(DEMO)/store.db --config demo-cpu --queue \
		--set 'matching=["real", "$(DEMO)/archive"]'  # image matching after training
	@echo "demo: the app opens at http://127.0.0.1:$(PORT); training runs in its Train tab"
	$(BIN)/amos-curator serve --db $(DEMO)/store.db --port $(PORT) --truth $(DEMO)/archive/truth.json

lint: venv
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# two workers, a test file to one worker (its module fixtures are built once); the session
# fixtures are built once for both (tests/conftest.py)
test: venv lint
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

# Every benchmark at full size, then one summary; writes bench/results/<date>-<host>.json
# (`python -m bench.readme` then regenerates the table in docs/benchmarks.md). They measure
# the demo's archive, store and export: made here first where missing, as `make demo` makes them.
bench: venv
	$(BIN)/pip install -q -r requirements-peers.txt  # bench/peers.py's peers (never the tool's)
	test -f $(DEMO)/archive/truth.json || $(BIN)/amos-curator synth $(DEMO)/archive --workers $(WORKERS)
	test -f $(DEMO)/store.db || $(BIN)/amos-curator run-all $(DEMO)/archive --db $(DEMO)/store.db \
		--workers $(WORKERS) --truth $(DEMO)/archive/truth.json --sheet $(DEMO)/selection.png
	test -f $(DEMO)/export/train_patches.pt || $(BIN)/amos-curator export --db $(DEMO)/store.db \
		--out $(DEMO)/export --overwrite --preset demo
	$(BIN)/python -m bench

# The change per figure between the last two files in bench/results.
bench-compare: venv
	$(BIN)/python -m bench.compare

clean:
	rm -rf $(DEMO) .pytest_cache
