name: nordland_surrogate
objective:
  model: forestsnet
  score: bcr
  direction: maximize
  tiebreak: recall@1
  bcr_eps: 0.001
data:
  path: ../shared/datasets/nordland64
  format: sequence
  split: blocks
fixed:
  image_size:
  - 32
  - 64
  epochs: 10
  width: 8
  stem: small
  stage1_stride: 2
  out_stage: 3
  block: bireal
  branch_gamma: 0.1
  images_per_place: 2
  two_stage: 0.5
  distill_weight: 10.0
  code: float
  val_curve: true
  test_split: true
params:
  lr:
    type: float
    low: 0.03
    high: 0.1
    log: true
  batch_size:
    type: int
    low: 16
    high: 128
    log: true
  depth:
    type: categorical
    choices:
    - 18
    - 34
  mixer_layers:
    type: int
    low: 5
    high: 8
    log: false
  descriptor_dim:
    type: categorical
    choices:
    - 256
    - 512
    - 1024
    - 2048
    - 4096
grid:
  points: 3
reference:
  keys:
  - depth
  mode: sweep
  lrs:
  - 0.003
  - 0.01
description: binary ForestsNet on Nordland, continuous design over lr, batch size,
  depth, L and descriptor size (surrogate benchmark)
