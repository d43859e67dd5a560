# ForestsNet Table 10: descriptor dimension 256..4096 x backbone depth 18/34/50.
# vprsearch run --space search_spaces/table10_descriptor_dim.yaml --optimizer grid --budget 15
name: table10_descriptor_dim
description: ForestsNet Table 10 ablation, descriptor dimension x depth (grid)
objective: {model: forestsnet, score: recall@1, direction: maximize, tiebreak: bcr}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 16, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1,
        lr: 2.0e-3, batch_size: 32, mixer_layers: 4}
reference: {keys: [depth], mode: sweep, lrs: [1.0e-3, 3.0e-3]}
params:
  descriptor_dim: {type: categorical, choices: [256, 512, 1024, 2048, 4096]}
  depth:          {type: categorical, choices: [18, 34, 50]}
grid: {points: 5}
