# quick: minutes on one core. Used by the tests and as the embedded default of the ablation grid,
# which trains 17 of these (2 at a time) in a shared 30-minute budget alongside evaluation.
description: Tiny ARPS policy (width 32, 4 video layers, l = 2) trained for a few hundred steps.
model:
  width: 32
  head_dim: 16
  mlp_ratio: 4.0
  video_layers: 4
  extract_layer: mid
  dct_keep: 4
  num_state_tokens: 32
  state_width: 32
  predictor_blocks: 3
  head_width: 32
  action_width: 32
  action_layers: 3
  text_dim: 128
train:
  steps: 160
  batch_size: 16
  lr: 1.0e-3
  threads: 1
  ckpt_every: 80
  log_every: 10
