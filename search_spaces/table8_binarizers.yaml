# ForestsNet Table 8: activation x weight binarizers on BiResNet-18 with Mixer Forests.
# Run it as a grid:  vprsearch run --space search_spaces/table8_binarizers.yaml --optimizer grid --budget 18
name: table8_binarizers
description: ForestsNet Table 8 ablation, activation x weight binarizers (grid)
objective: {model: forestsnet, score: recall@1, direction: maximize, tiebreak: bcr}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 16, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1, depth: 18,
        lr: 2.0e-3, batch_size: 32, mixer_layers: 4, descriptor_dim: 1024}
reference: {keys: [depth], mode: sweep, lrs: [1.0e-3, 3.0e-3]}
params:
  activation_binarizer: {type: categorical, choices: [ste_sign, approx_sign, dorefa, leaky_tanh, leaky_sign, leaky_sign_eq3]}
  weight_binarizer:     {type: categorical, choices: [ste_sign, magnitude_aware_sign, dorefa]}
grid: {points: 6}
