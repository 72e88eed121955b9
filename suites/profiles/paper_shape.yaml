# paper_shape: the report's depths and width ratios at one eighth of its widths, for measuring
# inference latency on a CPU where the cost is in the arithmetic, as at the report's scale, and
# not in per-operation overhead, as at `quick` and `mini`. Video expert 30 layers of width 384
# (l = 15), action expert 26 layers of width 192, M = 32, 3 predictor blocks, state width 128.
# Trainable, but not a training profile of the grid: `perturbation-suite latency --profile
# paper_shape`.
description: The report's depths at 1/8 of its widths (latency measurements on a CPU).
model:
  width: 384
  head_dim: 64
  mlp_ratio: 4.6667
  video_layers: 30
  extract_layer: 15
  dct_keep: 4
  num_state_tokens: 32
  state_width: 128
  predictor_blocks: 3
  head_width: 128
  action_width: 192
  action_layers: 26
  text_dim: 256
train:
  steps: 3000
  batch_size: 32
  lr: 5.0e-4
  threads: 2
  ckpt_every: 500
  log_every: 50
