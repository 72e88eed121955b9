# quick: one ARPS policy in 9-10 minutes on one core of an Intel Xeon host of the 2-core machine
# (22-23 on its AMD EPYC host).
# `train --profile quick` (docs/models.md, "Training") on 100 PushCube demonstrations at 64 px
# reaches >= 60 % in-domain with it; the ablation grid trains its rows at this scale with the budget
# its grid file sets (`train:`).
# Two video layers (l = 1): at width 32 the video objective over 2 x 128 future tokens is most
# of a step's cost, and two layers at 1,400-1,500 steps learned more in the same time than four
# layers at 1,000 (docs/models.md, "Why the policies were blind").
# 2,800 steps of 16 windows: at 1,400 the ARPS default's seeds spread 62-92 % in-domain (SD 13.7
# over five seeds), at 2,800 88-98 % (SD 4.2, mean 94.0); the same budget for every family
# (suites/ablations/seed_levers.yaml, docs/models.md, "Training seeds").
description: Tiny ARPS policy (width 32, 2 video layers, l = 1), 2,800 steps of 16 windows.
model:
  width: 32
  head_dim: 16
  mlp_ratio: 4.0
  video_layers: 2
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
  steps: 2800
  batch_size: 16
  lr: 1.0e-3
  threads: 1
  ckpt_every: 250
  log_every: 25
