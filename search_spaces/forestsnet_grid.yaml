# A coarse full grid of the ForestsNet space (54 configurations), small enough to
# evaluate completely on a 2-core CPU in well under an hour. Its finished grid run
# is the lookup table search_spaces/tables/forestsnet_grid.json used by
# `vprsearch replay` to compare optimizers over many seeds in seconds.
name: forestsnet_grid
description: Coarse full grid of ForestsNet (lr x depth x L x descriptor size) for replay tables
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 16, stem: imagenet, out_stage: 3, batch_size: 32}
reference: {keys: [depth], lr: 3.0e-3, batch_size: 32}
params:
  lr:             {type: float, low: 1.0e-3, high: 1.0e-2, log: true}
  depth:          {type: categorical, choices: [18, 34]}
  mixer_layers:   {type: categorical, choices: [1, 4, 8]}
  descriptor_dim: {type: categorical, choices: [256, 1024, 4096]}
grid: {points: 3}
