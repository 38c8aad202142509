# vla4d: the two commands a new user types are `make quick` (the main job on a small default) and `make test`.
# Every target that runs code sets the project up first; `make setup` is idempotent (seconds when nothing changed).
VENV   ?= .venv
PY     := $(VENV)/bin/python
EXTRAS ?=# comma-separated install extras: train (LeRobot's lerobot-train for ACT / diffusion)
STAMP   = $(VENV)/.vla4d-setup-stamp$(if $(EXTRAS),-$(subst $(comma),-,$(EXTRAS)))
comma  := ,
REQS   := requirements/lock.txt requirements/sim.txt requirements/train.txt pyproject.toml scripts/setup.sh
PYTEST_ARGS ?=

.PHONY: setup sysdeps test test-fast snapshot demos render render-status render-quick quick train eval baseline baseline-data baseline-train publish-baseline act-baseline ablation ablation-train grid tasks-manifest lint clean

setup: sysdeps $(STAMP)

sysdeps:
	@scripts/system_deps.sh

$(STAMP): $(REQS)
	scripts/setup.sh $(VENV) "$(EXTRAS)"
	@touch $@

# The whole suite, slow simulator checks included (what CI runs); with the train extra (tests run lerobot-train).
test: sysdeps
	@$(MAKE) --no-print-directory setup EXTRAS=train
	$(PY) -m ruff check .
	$(VENV)/bin/lint-imports
	$(PY) -m pytest $(PYTEST_ARGS)

# Unit tests only (no simulator): seconds.
test-fast: setup
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

# First thing to try: both views and a colour-mapped depth image of one task's init state 0.
SUITE ?= libero_spatial
TASK  ?= 0
OUT   ?= out/snapshot
snapshot: setup
	$(VENV)/bin/vla4d snapshot $(SUITE) $(TASK) --out $(OUT)

# Scripted-expert demos for all 40 tasks x 50 kept demos (resumable: a rerun keeps complete tasks).
DEMOS ?= data/demos
demos: setup
	$(VENV)/bin/vla4d demos generate --out $(DEMOS) --num 50

# The dataset: all 40 tasks x 50 demos of $(RENDER_INPUT) re-rendered into one LeRobot dataset at $(RENDER_OUT),
# in resumable shards (a killed run continues with its unfinished shards; same bytes for any WORKERS), plus
# manifests/dataset.json. With the default input it runs `make demos` first (resumable: complete tasks are
# skipped). For official LIBERO files: make render RENDER_INPUT=path/to/libero (holding <suite>/<task>_demo.hdf5).
# Extra options (--fps, --camera, --replay, --engine ray --address auto, ...): RENDER_ARGS="...".
RENDER_INPUT ?= $(DEMOS)
RENDER_OUT   ?= data/vla4d_libero
WORKERS      ?= 0# rendering processes; 0 = one per CPU (vla4d build's default), each with 1 llvmpipe thread
RENDER_ARGS  ?=
render: setup
ifeq ($(RENDER_INPUT),$(DEMOS))
	$(MAKE) demos DEMOS=$(DEMOS)
endif
	$(VENV)/bin/vla4d build --input $(RENDER_INPUT) --output $(RENDER_OUT) --demos-per-task 50 --shard-size 10 \
		--workers $(WORKERS) --manifest-out manifests/dataset.json $(RENDER_ARGS)

# Where `make render` stands (nothing rendered): shards done per suite, their measured CPU cost, the cost left.
render-status: setup
	$(VENV)/bin/vla4d build --input $(RENDER_INPUT) --output $(RENDER_OUT) --demos-per-task 50 --shard-size 10 \
		--status $(RENDER_ARGS)

# A few minutes: 2 scripted-expert demos of libero_spatial task 0, rendered in 2 shards into $(QUICK_OUT).
# `make render-quick RENDER_ARGS="--check-manifest manifests/quick.json"` compares with the checked-in manifest.
QUICK_DEMOS ?= data/demos_quick
QUICK_OUT   ?= data/vla4d_libero_quick
render-quick: setup
	$(VENV)/bin/vla4d demos generate --out $(QUICK_DEMOS) --suite libero_spatial --task 0 --num 2
	$(VENV)/bin/vla4d build --input $(QUICK_DEMOS) --output $(QUICK_OUT) --suite libero_spatial --task 0 \
		--demos-per-task 2 --shard-size 1 --workers $(WORKERS) --manifest-out $(QUICK_OUT).manifest.json $(RENDER_ARGS)

# The main job on a small built-in default: render-quick, then dt chunks (annotate chunk), validation of both
# datasets and a preview of episode 0 (MP4, contact sheet PNG, point-cloud PNG).
quick: render-quick
	$(VENV)/bin/annotate chunk $(QUICK_OUT) --out $(QUICK_OUT)_chunked --overwrite
	$(VENV)/bin/vla4d validate $(QUICK_OUT)
	$(VENV)/bin/vla4d validate $(QUICK_OUT)_chunked
	$(VENV)/bin/vla4d preview $(QUICK_OUT)_chunked --episode 0 --out $(QUICK_OUT)_preview
	@echo "done: dataset $(QUICK_OUT), chunked $(QUICK_OUT)_chunked, preview $(QUICK_OUT)_preview/episode_0{.mp4,.png,_points.png}"

# The compact VLA-4D (vla4d_model): train on a chunked dataset, then evaluate in closed loop in LIBERO.
# Defaults: the quick dataset of `make quick` and a short run (minutes on a CPU; it shows the loop, it does not
# solve the task). Real runs: make train TRAIN_DATA=data/vla4d_libero_chunked TRAIN_ARGS="--steps 20000".
TRAIN_DATA ?= $(QUICK_OUT)_chunked
POLICY     ?= out/vla4d_policy
TRAIN_ARGS ?= --steps 200 --batch-size 16
EVAL_ARGS  ?= --suite libero_spatial --task 0 --episodes 2 --video 1
train: setup
	$(VENV)/bin/vla4d-model train $(TRAIN_DATA) --out $(POLICY) $(TRAIN_ARGS)
eval: setup
	$(VENV)/bin/vla4d-model eval $(POLICY) --out $(POLICY)/eval $(EVAL_ARGS)

# A suite-level baseline: the suite's part of the full build (shards `make render` finished in $(RENDER_OUT).work are
# reused, the rest rendered), chunked, trained and evaluated in closed loop. Every step resumes or skips when done
# (training with the same options and data trains nothing; a killed evaluation continues from its episode log).
# Not while `make render` runs on the same work folder (it holds its lock). make baseline SUITE=libero_object
# The policy is the ablation grid's `full` row, `make ablation`'s the grid's `no4d` row: with the grid's shared
# options (benchmarks/grids/libero_spatial.json; a test keeps them equal) `make grid` reuses both, trained and
# evaluated. `make -j2 baseline-train ablation-train BASE_THREADS=1` trains the two side by side, a core each, on
# one feature cache (built once: its lock makes the second training wait for it).
# The model's own render of the suite: at its 64 px input size and without mirror reflections (the only
# reflective geom is the stove's base; the policy records it and evaluation renders the same; about as fast to
# render as 128 px, 4x smaller), in its own work folder (the full build's 128 px shards are not reused).
# BASE_RENDER= renders as `make render`. BASE_DEMOS=20 generates and renders the first 20 demos of each task
# (the same demos as the first 20 of 50: attempts are seeded) into data/vla4d_<suite>_64nr_d20. Every BASE_DEMOS
# shares one work folder (shards are keyed by their file and demos' content, as `make render`'s subsets are), so
# a later 50-demo build reuses a 20-demo build's shards, the first two of each task; a BASE_DEMOS below the count
# a demos folder already holds renders that folder's first BASE_DEMOS per task without regenerating them.
# BASE_LAYOUT_SCALE=1.75 samples the demos' initial layouts in BDDL regions widened 1.75x about their centres (the
# spread of LIBERO's benchmark init states, benchmarks/layout_spread.py) into $(DEMOS)_w1.75 and
# data/vla4d_<suite>_64nr_w1.75. BASE_ACTION_NOISE=0.2 injects noise into the demos' executed actions (DART; the
# expert's own commands are the labels, `vla4d demos generate --action-noise`), up to NOISY_MAX_STEPS steps per
# demo, into $(DEMOS)_n0.2 and data/vla4d_<suite>_64nr_n0.2. BASE_PLACE_DROP=0 has the expert set placed objects
# down instead of releasing them 1 cm above the support's top (a plate's rim: the bowl drops and slides 1-2 cm
# off-centre, where LIBERO's On allows 3 cm; benchmarks/expert_placement.py), into $(DEMOS)_p0 and
# data/vla4d_<suite>_64nr_p0.
BASE_RENDER    ?= --height 64 --width 64 --no-reflection
BASE_DEMOS     ?= 50
BASE_LAYOUT_SCALE ?= 1
BASE_WIDE      := $(if $(filter-out 1 1.0,$(BASE_LAYOUT_SCALE)),_w$(BASE_LAYOUT_SCALE))
BASE_ACTION_NOISE ?= 0
BASE_NOISY     := $(if $(filter-out 0 0.0,$(BASE_ACTION_NOISE)),_n$(BASE_ACTION_NOISE))
NOISY_MAX_STEPS ?= 300
BASE_PLACE_DROP ?= 0.01
BASE_DROP      := $(if $(filter-out 0.01,$(BASE_PLACE_DROP)),_p$(BASE_PLACE_DROP))
BASE_DEMOS_DIR ?= $(DEMOS)$(BASE_WIDE)$(BASE_NOISY)$(BASE_DROP)
BASE_INPUT     := $(if $(filter $(DEMOS),$(RENDER_INPUT)),$(BASE_DEMOS_DIR),$(RENDER_INPUT))
BASE_DATA      ?= data/vla4d_$(SUITE)_64nr$(if $(filter-out 50,$(BASE_DEMOS)),_d$(BASE_DEMOS))$(BASE_WIDE)$(BASE_NOISY)$(BASE_DROP)
BASE_WORK      ?= data/vla4d_$(SUITE)_64nr.work
BASE_POLICY    ?= data/grid_$(SUITE)/full
# The published libero_spatial model's training (models/vla4d_libero_spatial): 7,500 steps x 32, ~3.5 epochs of
# the suite's 67.8k frames, 20.6 min at 2 threads (194 samples/s on a 2-core Xeon, session 35; 105 with one).
# BASE_THREADS=1 when two trainings share the cores (make -j2 baseline-train ablation-train); threads do not
# enter the training key. LIBERO's standard evaluation: 50 init states per task.
BASE_THREADS   ?= 2
BASELINE_TRAIN ?= --steps 7500 --batch-size 32 --val-episodes 10 --val-pick spread --threads $(BASE_THREADS)
BASELINE_EVAL  ?= --episodes 50 --workers 0 --video 1
baseline-data: setup
ifeq ($(RENDER_INPUT),$(DEMOS))
	$(VENV)/bin/vla4d demos generate --out $(BASE_DEMOS_DIR) --suite $(SUITE) --num $(BASE_DEMOS) --workers $(WORKERS) \
		--layout-scale $(BASE_LAYOUT_SCALE) $(if $(BASE_NOISY),--action-noise $(BASE_ACTION_NOISE) --max-steps $(NOISY_MAX_STEPS)) \
		$(if $(BASE_DROP),--place-drop $(BASE_PLACE_DROP))
endif
	$(VENV)/bin/vla4d build --input $(BASE_INPUT) --suite $(SUITE) --demos-per-task $(BASE_DEMOS) --shard-size 10 \
		--work-dir $(BASE_WORK) --output $(BASE_DATA) --workers $(WORKERS) $(BASE_RENDER)
	test -f $(BASE_DATA)_chunked/meta/info.json || $(VENV)/bin/annotate chunk $(BASE_DATA) --out $(BASE_DATA)_chunked
baseline-train: baseline-data
	$(VENV)/bin/vla4d-model train $(BASE_DATA)_chunked --out $(BASE_POLICY) $(BASELINE_TRAIN)
baseline: baseline-train
	$(VENV)/bin/vla4d-model eval $(BASE_POLICY) --suite $(SUITE) --out $(BASE_POLICY)/eval $(BASELINE_EVAL)

# The evaluated baseline as others get it: checkpoint + model card in models/vla4d_$(SUITE)/, the evaluation,
# training log and exact commands in benchmarks/results/policy/$(SUITE)/ (refused if the evaluation is not
# complete or not of this checkpoint).
publish-baseline: setup
	$(VENV)/bin/vla4d-model publish $(BASE_POLICY) --eval $(BASE_POLICY)/eval --name vla4d_$(SUITE) \
		--results-name $(SUITE)

# The paper's main ablation on the same suite: no 4D cues (--fusion none: no 3D points, no time), the same data,
# training and episodes as `make baseline`, then both evaluations side by side with a paired test
# (vla4d-model compare -> $(BASE_POLICY)_compare/compare.{md,png}).
ABLATION       ?= --fusion none
ABL_POLICY     ?= data/grid_$(SUITE)/no4d
ablation-train: baseline-data
	$(VENV)/bin/vla4d-model train $(BASE_DATA)_chunked --out $(ABL_POLICY) $(BASELINE_TRAIN) $(ABLATION)
ablation: ablation-train baseline
	$(VENV)/bin/vla4d-model eval $(ABL_POLICY) --suite $(SUITE) --out $(ABL_POLICY)/eval $(BASELINE_EVAL)
	$(VENV)/bin/vla4d-model compare $(BASE_POLICY)/eval $(ABL_POLICY)/eval --out $(BASE_POLICY)_compare

# LeRobot's ACT on the same data (issue 25's baseline row): exported to LeRobot's LIBERO layout, trained from scratch
# with lerobot-train (dim 256, 2+1 layers, chunk 20: benchmarks/results/lerobot_act_cost.md; ~8 CPU-hours on one
# core), evaluated by vla4d-model eval on ACT_EPISODES init states per task. Resumable; needs `make baseline-data`.
ACT_OUT      ?= data/lerobot_act_$(SUITE)
ACT_EPISODES ?= 10
ACT_STEPS    ?= 20000
act-baseline: baseline-data
	scripts/lerobot_act_baseline.sh $(VENV) $(BASE_DATA)_chunked $(ACT_OUT) $(SUITE) $(ACT_EPISODES) $(ACT_STEPS)

# The paper's ablation grid (issue tables: 4D cues, fusion, action representation, inputs, seeds) on one suite:
# every row trains and evaluates, skipping what is done (a killed run resumes), then the tables with paired tests.
# `make grid GRID_ARGS=--plan` shows which rows are done and what each cost. Needs `make baseline`'s chunked data
# for the rows not yet in the grid's committed store (benchmarks/results/policy/grid_<suite>: each finished row,
# restored on a new machine without training or evaluating; commit it after a session's rows).
GRID      ?= benchmarks/grids/libero_spatial.json
GRID_OUT  ?= data/grid_$(SUITE)
GRID_ARGS ?=
grid: setup
	$(VENV)/bin/vla4d-model grid $(GRID) --out $(GRID_OUT) --tables-out benchmarks/results/policy $(GRID_ARGS)

# Regenerate manifests/tasks.json from the installed LIBERO (checked in; a test compares them).
tasks-manifest: setup
	$(VENV)/bin/vla4d tasks --write manifests/tasks.json

lint: setup
	$(PY) -m ruff check .
	$(VENV)/bin/lint-imports

clean:
	rm -rf .vla4d out .pytest_cache
