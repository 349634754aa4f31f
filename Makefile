# slotctl: `make demo` installs and runs the pipeline on the default scene; `make test` installs and runs the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   := datasets/demo.h5

.PHONY: install demo test bench clean demo-clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check -e '.[test]'
	@# robosuite pulls opencv-python; the user chose opencv-python-headless. Both own cv2/: keep only headless.
	@if $(BIN)/pip show --quiet opencv-python >/dev/null 2>&1; then \
	  $(BIN)/pip uninstall --quiet -y opencv-python && \
	  $(BIN)/pip install --quiet --disable-pip-version-check --force-reinstall --no-deps \
	    "opencv-python-headless==$$($(BIN)/pip show opencv-python-headless | sed -n 's/^Version: //p')"; fi
	$(BIN)/python -m slotctl.sim.glcheck
	@touch $(STAMP)

demo: install
	$(BIN)/slotctl collect --out $(DEMO) --episodes 20 --steps 20 --workers 2 --resume
	$(BIN)/slotctl info $(DEMO) --check
	$(BIN)/slotctl train-transport $(DEMO) --out checkpoints/demo-transport --steps 800 --batch 16 --eval-every 400 --resume
	$(BIN)/slotctl evaluate checkpoints/demo-transport $(DEMO) --split valid
	$(BIN)/slotctl train-gnn $(DEMO) --transport checkpoints/demo-transport --out checkpoints/demo-gnn --model gnn \
	  --steps 600 --cache-dir checkpoints/slot-cache --resume
	$(BIN)/slotctl train-gnn $(DEMO) --transport checkpoints/demo-transport --out checkpoints/demo-mlp --model mlp \
	  --steps 600 --cache-dir checkpoints/slot-cache --resume
	$(BIN)/slotctl evaluate checkpoints/demo-gnn $(DEMO) --split valid --compare checkpoints/demo-mlp
	$(BIN)/slotctl rollout checkpoints/demo-gnn --data $(DEMO) --episode 0 --out results/demo-rollout

test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python benchmarks/collect.py
	$(BIN)/python benchmarks/transport.py
	$(BIN)/python benchmarks/dynamics.py
	$(BIN)/python benchmarks/plan.py

demo-clean:
	rm -rf $(DEMO) $(DEMO).parts checkpoints/demo-transport checkpoints/demo-gnn checkpoints/demo-mlp \
	  checkpoints/slot-cache results/demo-rollout

clean: demo-clean
	rm -rf $(VENV) build src/*.egg-info
