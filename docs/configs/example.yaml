# An experiment config for `lzbench run --config` and `lzbench train --config` (docs/configs.md).
# Every key is optional: what is left out takes the built-in default, and a flag on the command line
# (--methods, --datasets, --backend, --scale, --seed/--seeds, --metric-mode, --set) overrides the file.
#
#   lzbench run --config docs/configs/example.yaml --dump-config      # what would run, resolved
#   lzbench train --config docs/configs/example.yaml                  # train ahead (or under torchrun)
#   lzbench run --config docs/configs/example.yaml --out runs/example
#   lzbench run --config docs/configs/example.yaml --scale smoke --seeds 0 --out runs/example-smoke

# names or globs (lzbench methods / lzbench datasets list them); real data as semantickitti:PATH
methods: [scherer, cenet-ortho]
datasets: [holyrood-paradise-sim, lighthouse-bell412-sim]
# learned methods run under each; scherer (no network) runs once, recorded under backend "numpy"
backends: [torch, onnxruntime]
scale: quick                 # smoke | quick | paper: the preset of every method's settings
seeds: [0, 1, 2]             # every cell once per seed: its own data, training, checkpoint, record
metric_mode: strict          # strict | reference (the paper code's ioueval)

# Per-method options over the scale's preset (each method declares them as its Options dataclass; the
# typed options of each method check names, types and allowed values before anything runs).
# Options are part of the checkpoint key: `lzbench train` with these options makes the checkpoint
# that `lzbench run` with the same options evaluates.
options:
  cenet-ortho:
    width: 0.5               # half the paper's channel width
  scherer:
    cell: 3.0                # the grid cell in metres (the default)
