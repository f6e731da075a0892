# The smallest experiment: one heuristic on one synthetic preset at smoke scale (seconds on a laptop).
# tests/test_experiment.py trains it with `lzbench train --config` and checks that
# `lzbench run --config` then evaluates that checkpoint without fitting again.
#
#   lzbench train --config docs/configs/smoke.yaml
#   lzbench run --config docs/configs/smoke.yaml --out runs/smoke-config
methods: [scherer]
datasets: [holyrood-paradise-sim]
backends: [torch]            # scherer has no network: it runs once, recorded under backend "numpy"
scale: smoke
seeds: [0]
options:
  scherer: {cell: 2.5}       # a non-default grid cell (m): its own checkpoint, not the preset's
