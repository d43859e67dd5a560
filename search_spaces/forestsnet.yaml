# ForestsNet (binary ResNet + Leaky Sign + DoReFa weights + Mixer Forests) on the
# embedded synthetic forest data. The score is BCR (ForestsNet Eq. 13) against the
# full-precision twin, trained once per depth; ties are broken by Recall@1.
# Sized for CPUs: 64x64 images, 16 first-stage channels, Mixer Forests on stage 3;
# a trial takes about 10-40 s on one core.
name: forestsnet
description: ForestsNet hyperparameters (lr, batch size, depth, L, descriptor size, binarizers, code) on synthetic forest places
objective: {model: forestsnet, score: bcr, direction: maximize, tiebreak: recall@1}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 16, stem: imagenet, out_stage: 3}
reference: {keys: [depth], lr: 3.0e-3, batch_size: 32}
params:
  lr:                   {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  batch_size:           {type: int, low: 16, high: 64, log: true}
  depth:                {type: categorical, choices: [18, 34, 50]}
  mixer_layers:         {type: int, low: 1, high: 8}
  descriptor_dim:       {type: categorical, choices: [256, 512, 1024, 2048, 4096]}
  activation_binarizer: {type: categorical, choices: [leaky_sign, leaky_sign_eq3, leaky_tanh, approx_sign, ste_sign, dorefa]}
  weight_binarizer:     {type: categorical, choices: [dorefa, magnitude_aware_sign, ste_sign]}
  code:                 {type: categorical, choices: [float, uint8, bits, sign]}
grid: {points: 3}
