# lzbench: `make bench` (the main job) and `make test`. Both build the environment first.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
SCALE   ?= quick
OUT     ?= reports/quick
BACKENDS ?= torch,onnxruntime
# make bench SEEDS=0,1,2: every cell once per seed; the report gives mean +- std over seeds beside
# each cell's bootstrap interval (the README's table comes from such a run)
SEEDS   ?= 0
STAMP   := $(VENV)/.installed
export LZBENCH_CACHE ?= $(CURDIR)/.cache/lzbench

.PHONY: sim2real setup bench test test-fast lint typecheck smoke-gate benchmarks baseline clean paper-smoke

setup: $(STAMP)

# Idempotent: re-runs only when pyproject.toml changes. torch==2.13.0 first, so pip takes the CPU
# wheel on this machine's disk instead of resolving a multi-GB CUDA build.
$(STAMP): pyproject.toml
	@if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then \
	  echo "installing Debian's libusb-1.0-0 (open3d needs it)"; \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null 2>&1 || \
	  echo "warning: could not install libusb-1.0-0; open3d may fail to import"; fi
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

bench: $(STAMP)
	$(BIN)/lzbench run --scale $(SCALE) --backend $(BACKENDS) --seeds $(SEEDS) --out $(OUT) --resume
	$(BIN)/lzbench report $(OUT) --format md,csv,html
	@echo "report: $(OUT)/report.md  and  $(OUT)/report.html"

# The unit tests, then the smoke benchmark gated against the committed baseline: a change that
# makes any method less accurate (or less safe) beyond the tolerances fails `make test`.
test: $(STAMP)
	$(BIN)/python -m pytest
	$(MAKE) --no-print-directory smoke-gate

# The unit tests without those marked slow (over 3 s each on the 2-core machine), for quick checks
# while editing; `make test` (and CI) still runs them all.
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

SMOKE_OUT := .cache/smoke-run
smoke-gate: $(STAMP)
	$(BIN)/lzbench run --scale smoke --datasets holyrood-paradise-sim --backend torch,onnxruntime --out $(SMOKE_OUT) --force --retrain --no-progress
	$(BIN)/lzbench compare reports/baselines/smoke.json $(SMOKE_OUT)/results.json

LINT_PATHS := lzbench methods datasets tests docs/perf
lint: $(STAMP)
	$(BIN)/ruff check $(LINT_PATHS)
	$(BIN)/ruff format --check $(LINT_PATHS)

# mypy on the core packages; which files (lzbench/ without sim/ and report/) is set in
# pyproject.toml's [tool.mypy], so an editor's mypy checks the same set.
typecheck: $(STAMP)
	$(BIN)/mypy

# pytest-benchmark micro-benchmarks of the hot paths, saved under reports/benchmarks/.
benchmarks: $(STAMP)
	$(BIN)/python -m pytest tests/benchmarks --benchmark-enable --benchmark-only \
	  --benchmark-storage=reports/benchmarks --benchmark-autosave

# Regenerate the committed smoke-scale baseline that CI compares against (then commit it).
baseline: $(STAMP)
	$(BIN)/lzbench run --scale smoke --datasets holyrood-paradise-sim --backend torch,onnxruntime --out $(SMOKE_OUT) --force --retrain --no-progress
	cp $(SMOKE_OUT)/results.json reports/baselines/smoke.json

# The paper's configuration on this machine (issue 18; not in CI): generate one preset at
# --scale paper, then PAPER_STEPS training steps of each learned method (`lzbench train --set
# max_steps=N`), each killed if its resident set passes PAPER_CAP_GB, printing every run's peak RSS,
# wall time and the estimate of the whole fit (docs/perf/paper-scale.md). The crops are cut once into
# the crop cache. Data generated elsewhere: make paper-smoke PAPER_DATA=/path/to/paper-hp
PAPER_DATA  ?= .cache/paper-hp
PAPER_STEPS ?= 2
PAPER_CAP_GB ?= 12
PAPER_METHODS ?= cenet-ortho,cenet-spherical,fidnet,convpoint
# a CPU step of the reference batch (6) holds ~15 GiB of activations: batch 2 fits (paper-scale.md)
PAPER_SET ?= batch_size=2
paper-smoke: $(STAMP)
	test -f $(PAPER_DATA)/dataset.json || (ulimit -v $$(( $(PAPER_CAP_GB) * 1048576 )); \
	  $(BIN)/lzbench generate holyrood-paradise-sim --scale paper --seed 0 --out $(PAPER_DATA) --quiet)
	$(BIN)/python docs/perf/paper_memory.py --data $(PAPER_DATA) --methods $(PAPER_METHODS) --steps $(PAPER_STEPS) \
	  --cap-gb $(PAPER_CAP_GB) --cache $(LZBENCH_CACHE) --set "$(PAPER_SET)" --out .cache/paper-smoke.json

clean:
	rm -rf .cache reports/quick

# Sim-to-real (issue 14, not in CI): the six real classified airborne tiles in tests/data (provenance in
# its README) imported with --splits val=00, then every map-crop method fitted on each synthetic preset
# (the checkpoints `make bench` cached; SIM2REAL_TRAIN=...-dr for the domain-randomised presets) and
# evaluated on each whole tile; scherer with its published thresholds (untuned) beside them.
# Raw-scan methods are skipped cells: a map tile has no scans.
SIM2REAL_OUT   ?= reports/sim2real
SIM2REAL_DATA  ?= .cache/sim2real
SIM2REAL_TRAIN ?= holyrood-paradise-sim,lighthouse-bell412-sim,hkairport-amtown-sim
SIM2REAL_METHODS ?= scherer,convpoint,cenet-ortho
# more method options for the fits, e.g. SIM2REAL_SET="--set cenet-ortho.height_ref=ground" (docs/sim2real.md)
SIM2REAL_SET ?=
SIM2REAL_TILES := $(basename $(notdir $(wildcard tests/data/*.laz)))
sim2real: $(STAMP)
	@for t in $(SIM2REAL_TILES); do test -f $(SIM2REAL_DATA)/$$t/dataset.json || \
	  $(BIN)/lzbench import las tests/data/$$t.laz --out $(SIM2REAL_DATA)/$$t --splits val=00 --no-progress || exit 1; done
	$(BIN)/lzbench run --methods $(SIM2REAL_METHODS) --train-on $(SIM2REAL_TRAIN) --scale $(SCALE) --resume \
	  --datasets $$(for t in $(SIM2REAL_TILES); do printf 'semantickitti:%s,' $(SIM2REAL_DATA)/$$t; done | sed 's/,$$//') \
	  --set scherer.tune=false $(SIM2REAL_SET) --out $(SIM2REAL_OUT)
	$(BIN)/lzbench report $(SIM2REAL_OUT) --format md,csv
