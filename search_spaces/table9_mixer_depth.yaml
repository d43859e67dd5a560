# ForestsNet Table 9: Mixer Forests layers L = 1..8 x backbone depth 18/34/50.
# vprsearch run --space search_spaces/table9_mixer_depth.yaml --optimizer grid --budget 24
name: table9_mixer_depth
description: ForestsNet Table 9 ablation, mixer layers L x depth (grid)
objective: {model: forestsnet, score: recall@1, direction: maximize, tiebreak: bcr}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 16, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1,
        lr: 2.0e-3, batch_size: 32, descriptor_dim: 1024}
reference: {keys: [depth], mode: sweep, lrs: [1.0e-3, 3.0e-3]}
params:
  mixer_layers: {type: int, low: 1, high: 8}
  depth:        {type: categorical, choices: [18, 34, 50]}
grid: {points: 8}
