# slotctl: `make demo` installs and runs the pipeline on the default scene; `make test` installs and runs the tests.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo baselines test bench results clean demo-clean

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

# The demo: the paper's pipeline end to end on the default scene, under 30 minutes from a fresh clone on 2 CPU cores.
# Training budgets are steps capped by minutes: a fast CPU stops at the steps, a slow one at the minutes, and the
# schedules are fractions of whichever ends the run. Most of the time goes to SlotTransport, then to SlotGNN (the
# planner is only as good as it); the Slot Attention baseline and SlotMLP get what shows them, and the report says
# that their budgets are smaller.
# Every stage is a file in $(R); a stage whose file exists is reused (like make), `make demo-clean` starts over.
R       := results/demo
TRAIN   := datasets/demo-train.h5
TEST    := datasets/demo-test.h5
SC      := $(BIN)/slotctl
STAGE   := scripts/stage
EPISODES ?= 60
T_STEPS ?= 6000
T_MIN   ?= 14
B_STEPS ?= 3000
B_MIN   ?= 2
G_MIN   ?= 5
D_MIN   ?= 1
BL_MIN  ?= 2
TRIALS  ?= 8
PUSHES  ?= 10
CACHE   := --cache-dir checkpoints/slot-cache
BASELINES = $(patsubst checkpoints/demo-%/latest,%,$(wildcard checkpoints/demo-forwgnn/latest checkpoints/demo-kinet/latest))

demo: install $(R)/eval-transport.json $(R)/eval-slot-attention.json $(R)/eval-dynamics.json $(R)/rollout.json \
      $(R)/plan.json
	@$(SC) report $(R)

$(R)/collect-train.json: | $(STAMP)
	@$(STAGE) "collect $(EPISODES) training episodes x 20 pushes (seed 0)" $@ -- \
	  $(SC) collect --out $(TRAIN) --episodes $(EPISODES) --steps 20 --seed 0 --workers 2 --resume --json
$(R)/collect-test.json: | $(STAMP)
	@$(STAGE) "collect 8 held-out episodes (seed 1)" $@ -- \
	  $(SC) collect --out $(TEST) --episodes 8 --steps 20 --seed 1 --workers 2 --resume --json
$(R)/train-transport.json: $(R)/collect-train.json
	@$(STAGE) "train SlotTransport: $(T_STEPS) steps or $(T_MIN) minutes, whichever comes first" $@ -- \
	  $(SC) train-transport $(TRAIN) --out checkpoints/demo-transport --steps $(T_STEPS) --time-limit $(T_MIN) \
	  --eval-every 1000 --candidates 2 --resume --json
$(R)/train-slot-attention.json: $(R)/collect-train.json
	@$(STAGE) "train the Slot Attention baseline (--no-transport): $(B_STEPS) steps or $(B_MIN) minutes" $@ -- \
	  $(SC) train-transport $(TRAIN) --out checkpoints/demo-slot-attention --no-transport --steps $(B_STEPS) \
	  --time-limit $(B_MIN) --eval-every 1000 --resume --json
$(R)/eval-%.json: $(R)/train-%.json $(R)/collect-test.json
	@$(STAGE) "evaluate $* on held-out scenes" $@ -- \
	  $(SC) evaluate checkpoints/demo-$* $(TEST) --split all --out $(R)/eval-$*.png --json
$(R)/train-gnn.json: $(R)/train-transport.json
	@$(STAGE) "train SlotGNN for $(G_MIN) minutes" $@ -- \
	  $(SC) train-gnn $(TRAIN) --transport checkpoints/demo-transport --out checkpoints/demo-gnn --model gnn \
	  --time-limit $(G_MIN) $(CACHE) --resume --json
$(R)/train-mlp.json: $(R)/train-transport.json
	@$(STAGE) "train the SlotMLP ablation for $(D_MIN) minutes" $@ -- \
	  $(SC) train-gnn $(TRAIN) --transport checkpoints/demo-transport --out checkpoints/demo-mlp --model mlp \
	  --time-limit $(D_MIN) $(CACHE) --resume --json
$(R)/eval-dynamics.json: $(R)/train-gnn.json $(R)/train-mlp.json $(R)/collect-test.json
	@$(STAGE) "evaluate SlotGNN beside SlotMLP (1-step and 10-step rollouts)" $@ -- \
	  $(SC) evaluate checkpoints/demo-gnn $(TEST) --split all --compare checkpoints/demo-mlp \
	  $(foreach b,$(BASELINES),--compare checkpoints/demo-$(b)) --out $(R)/rollout-error.png --json
# Table II's baselines join the table once trained: `make baselines` trains them (BL_MIN minutes each) and re-evaluates
$(R)/train-forwgnn.json $(R)/train-kinet.json: $(R)/train-%.json: $(R)/collect-train.json
	@$(STAGE) "train the $* baseline for $(BL_MIN) minutes" $@ -- \
	  $(SC) train-gnn $(TRAIN) --out checkpoints/demo-$* --model $* --time-limit $(BL_MIN) --resume --json
baselines: install $(R)/train-forwgnn.json $(R)/train-kinet.json
	@rm -f $(R)/eval-dynamics.json
	@$(MAKE) --no-print-directory demo
$(R)/rollout.json: $(R)/train-gnn.json $(R)/collect-test.json
	@$(STAGE) "roll SlotGNN out over 10 pushes of a held-out episode" $@ -- \
	  $(SC) rollout checkpoints/demo-gnn --data $(TEST) --episode 0 --horizon 10 --out $(R)/rollout --json
$(R)/plan.json: $(R)/train-gnn.json $(R)/train-mlp.json
	@$(STAGE) "plan pushes toward goal images: $(TRIALS) simulated trials of up to $(PUSHES) pushes" $@ -- \
	  $(SC) plan checkpoints/demo-gnn --sim --trials $(TRIALS) --max-steps $(PUSHES) --compare checkpoints/demo-mlp \
	  --out $(R)/plan --json
test: install
	$(BIN)/python -m pytest -q

bench: install
	$(BIN)/python benchmarks/collect.py --save
	$(BIN)/python benchmarks/transport.py --save
	$(BIN)/python benchmarks/dynamics.py --save
	$(BIN)/python benchmarks/plan.py --precision fp32 --save
	$(BIN)/python benchmarks/plan.py --save
	$(BIN)/python benchmarks/render_results.py

results: install  # docs/results.md from results/bench/*.json
	$(BIN)/python benchmarks/render_results.py

demo-clean:
	rm -rf $(TRAIN) $(TRAIN).parts $(TEST) $(TEST).parts checkpoints/demo-transport checkpoints/demo-slot-attention \
	  checkpoints/demo-gnn checkpoints/demo-mlp checkpoints/slot-cache $(R)

clean: demo-clean
	rm -rf $(VENV) build src/*.egg-info
