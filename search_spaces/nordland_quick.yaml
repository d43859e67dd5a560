# A cheap real objective for live optimizer comparisons: the surrogate benchmark's
# space and recipe (search_spaces/nordland_surrogate.yaml) at a low fidelity, 16x32
# images and 2 epochs, scored by validation Recall@1. A trial costs about a tenth of a
# surrogate-design trial, so ROA, shuffled grid, random and TPE can each be run live
# with several seeds at an equal budget on a 2-core machine:
#
#   vprsearch run --space search_spaces/nordland_quick.yaml --optimizer roa --budget 16 \
#       --workers 1 --threads 1 --seed S --run-dir benchmarks/live_runs/roa-sS
#   vprsearch compare benchmarks/live_runs/* --out benchmarks/live_runs/comparison
#
# It is a different landscape from the full-fidelity one the surrogate models (fewer
# epochs favour larger learning rates), so it checks the optimizers' ranking on a real
# objective, not the surrogate's predictions point by point.
name: nordland_quick
description: binary ForestsNet on Nordland at a cheap fidelity (16x32 images, 2 epochs) over the surrogate benchmark's five parameters, for live optimizer comparisons
objective: {model: forestsnet, score: recall@1, direction: maximize}
data: {path: ../shared/datasets/nordland64, format: sequence, split: blocks}
fixed: {image_size: [16, 32], epochs: 2, width: 8, stem: small, stage1_stride: 2, out_stage: 3,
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
