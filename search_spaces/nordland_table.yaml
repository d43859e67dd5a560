# The real-data lookup table: a full grid of binary ForestsNet-18/34 trials on Nordland
# (winter queries, summer database, +-2 frames, 32x64 images), over the five mission
# hyperparameters: learning rate, batch size, depth, mixer layers L, descriptor size.
#
#   vprsearch run --space search_spaces/nordland_table.yaml --optimizer grid \
#       --data ../shared/datasets/nordland64 --data-format sequence --workers 2 --seed 0
#
# then the same with --seed 1 and --seed 2, --budget 8 and
# --opt order=shuffled --opt order_seed=0 (the same 8 configurations, two more training
# seeds), and `vprsearch table RUN0 RUN1 RUN2 -o search_spaces/tables/nordland_grid.json`.
# Sized for about 2 hours on 2 CPU cores in all: width 8, 10 epochs, the recipe of the
# Nordland benchmark (bireal blocks, two-stage binarisation for half the epochs,
# similarity distillation from the full-precision twin), the route cut into
# interleaved blocks so that validation looks like test. Every trial records its
# per-epoch validation curve and its test-split figures (the search sees validation only).
name: nordland_table
description: binary ForestsNet on Nordland, full grid over lr, batch size, depth, L and descriptor size (lookup table)
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {path: ../shared/datasets/nordland64, format: sequence, split: blocks}
fixed: {image_size: [32, 64], epochs: 10, width: 8, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1, images_per_place: 2, two_stage: 0.5, distill_weight: 10.0,
        code: float, val_curve: true, test_split: true}
reference: {keys: [depth], mode: sweep, lrs: [3.0e-3, 1.0e-2]}
params:
  lr:             {type: float, low: 3.0e-3, high: 3.0e-2, log: true}
  batch_size:     {type: int, low: 64, high: 128, step: 64}
  depth:          {type: categorical, choices: [18, 34]}
  mixer_layers:   {type: int, low: 1, high: 4, step: 3}
  descriptor_dim: {type: categorical, choices: [256, 1024]}
grid: {points: 3}
