# The continuous real-data benchmark: a space-filling (scrambled Sobol') design of real
# binary ForestsNet trials on Nordland over the five mission hyperparameters, searched
# as a user would search them, with learning rate wide enough (1e-3 .. 1e-1) that the
# best region is inside the range. A surrogate fitted to these trials
# (`vprsearch surrogate`) lets every optimizer run on the continuous space, with the
# measured seed noise, as HPOBench and YAHPO Gym do.
#
#   vprsearch run --space search_spaces/nordland_surrogate.yaml --optimizer sobol \
#       --budget 64 --workers 2 --threads 1 --seed 0 --run-dir benchmarks/surrogate_runs/design-s0
#
# then the first 16 points again with two more training seeds (--seed 1 and --seed 2,
# --budget 16, --opt scramble_seed=0), and `vprsearch surrogate` over the runs.
# The recipe and split of the grid table (search_spaces/nordland_table.yaml): width 8,
# 10 epochs, bireal blocks, two-stage binarisation, distillation from the twin,
# interleaved blocks; each trial records its validation curve and its test figures.
name: nordland_surrogate
description: binary ForestsNet on Nordland, continuous design over lr, batch size, depth, L and descriptor size (surrogate benchmark)
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {path: ../shared/datasets/nordland64, format: sequence, split: blocks}
fixed: {image_size: [32, 64], epochs: 10, width: 8, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1, images_per_place: 2, two_stage: 0.5, distill_weight: 10.0,
        code: float, val_curve: true, test_split: true}
reference: {keys: [depth], mode: sweep, lrs: [3.0e-3, 1.0e-2]}
params:
  lr:             {type: float, low: 1.0e-3, high: 1.0e-1, log: true}
  batch_size:     {type: int, low: 16, high: 128, log: true}
  depth:          {type: categorical, choices: [18, 34]}
  mixer_layers:   {type: int, low: 1, high: 8}
  descriptor_dim: {type: categorical, choices: [256, 512, 1024, 2048, 4096]}
grid: {points: 3}
