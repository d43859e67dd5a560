# Design points along the training-collapse cliff of the Nordland surrogate's space: the
# same space (search_spaces/nordland_surrogate.yaml) narrowed to lr 0.03 .. 0.1 and
# L 5 .. 8, where 4 of the design's 11 configurations collapsed (3 of them again under
# two more training seeds). A surrogate fitted to the design and these trials together
# sees the cliff at a resolution the 128-point design does not have.
#
#   vprsearch run --space benchmarks/surrogate_runs/cliff.yaml --optimizer sobol --budget 16 \
#       --workers 2 --threads 1 --seed 0 --run-dir benchmarks/surrogate_runs/cliff-s0
#
name: nordland_surrogate
description: binary ForestsNet on Nordland, continuous design over lr, batch size, depth, L and descriptor size (surrogate benchmark)
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {path: ../shared/datasets/nordland64, format: sequence, split: blocks}
fixed: {image_size: [32, 64], epochs: 10, width: 8, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1, images_per_place: 2, two_stage: 0.5, distill_weight: 10.0,
        code: float, val_curve: true, test_split: true}
reference: {keys: [depth], mode: sweep, lrs: [3.0e-3, 1.0e-2]}
params:
  lr:             {type: float, low: 3.0e-2, high: 1.0e-1, log: true}
  batch_size:     {type: int, low: 16, high: 128, log: true}
  depth:          {type: categorical, choices: [18, 34]}
  mixer_layers:   {type: int, low: 5, high: 8}
  descriptor_dim: {type: categorical, choices: [256, 512, 1024, 2048, 4096]}
grid: {points: 3}
