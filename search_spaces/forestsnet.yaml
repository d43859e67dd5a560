# ForestsNet (binary ResNet + Leaky Sign + DoReFa weights + Mixer Forests) on the
# embedded synthetic forest data. The score is BCR (ForestsNet Eq. 13) against the
# full-precision twin, trained once per depth; ties are broken by Recall@1.
# Sized for CPUs (the README main job fits 10 minutes on 2 cores): 64x64 images, 8 first-stage channels, a 3x3 stride-1 stem and three
# stride-2 stages, so Mixer Forests aggregates an 8x8 map; trained with the
# multi-similarity recipe (vprsearch/train.py). The twin's lr is chosen by a sweep.
# channels_last: NHWC convolutions, 1.4x faster on CPUs (README, Models).
name: forestsnet
description: ForestsNet hyperparameters (lr, batch size, depth, L, descriptor size, binarizers, code) on synthetic forest places
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 10, width: 8, stem: small, stage1_stride: 2, out_stage: 3,
        block: bireal, branch_gamma: 0.1, channels_last: true}
reference: {keys: [depth], mode: sweep, lrs: [3.0e-3, 1.0e-2]}
params:
  lr:                   {type: float, low: 1.0e-3, high: 3.0e-2, log: true}
  batch_size:           {type: int, low: 16, high: 64, log: true}
  depth:                {type: categorical, choices: [18, 34, 50]}
  mixer_layers:         {type: int, low: 1, high: 8}
  descriptor_dim:       {type: categorical, choices: [256, 512, 1024, 2048, 4096]}
  activation_binarizer: {type: categorical, choices: [leaky_sign, leaky_sign_eq3, leaky_tanh, approx_sign, ste_sign, dorefa]}
  weight_binarizer:     {type: categorical, choices: [dorefa, magnitude_aware_sign, ste_sign]}
  code:                 {type: categorical, choices: [float, uint8, bits, thermometer, sign]}
grid: {points: 3}
