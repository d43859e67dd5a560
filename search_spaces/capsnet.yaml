# The CapsNet descriptor of ROADL-VPRSI (§3.1) with binary codes and Minkowski
# matching (§3.3), tuned for Recall@1 as ROADL-VPRSI tunes it with ROA: learning
# rate, batch size and the number of hidden (conv) layers, plus routing iterations,
# descriptor size, binarizers and the code. A trial takes about 10-20 s on one core.
name: capsnet
description: CapsNet descriptor (ROADL-VPRSI) with binary codes on synthetic forest places
objective: {model: capsnet, score: recall@1, direction: maximize, tiebreak: mae}
data: {dataset: synthetic}
fixed: {image_size: [64, 64], epochs: 20, width: 32, capsule_dim: 16, block: bireal}
reference: {keys: [depth], mode: sweep, lrs: [1.0e-3, 3.0e-3]}
params:
  lr:                   {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
  batch_size:           {type: int, low: 16, high: 64, log: true}
  depth:                {type: int, low: 2, high: 5}
  routing_iters:        {type: int, low: 1, high: 5}
  descriptor_dim:       {type: categorical, choices: [128, 256, 512]}
  activation_binarizer: {type: categorical, choices: [none, leaky_sign, ste_sign]}
  weight_binarizer:     {type: categorical, choices: [none, dorefa, magnitude_aware_sign]}
  code:                 {type: categorical, choices: [float, uint8, bits, thermometer, sign]}
  minkowski_p:          {type: int, low: 1, high: 3}
grid: {points: 3}
