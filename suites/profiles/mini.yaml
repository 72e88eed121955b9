# mini: the scale meant to reach the success bar (>= 60 % in-domain on PickCube-v1 and
# PushCube-v1) in about 45 minutes of training on the 2-core machine; on 300 demos per task at
# 64 px it reaches 74 % PickCube and 98 % PushCube evaluated at `--replan 4` (README).
# Two torch threads: on the 2-core machine, with nothing else running, a step at two threads
# makes 1.6x the samples/s of one (docs/performance.md); an earlier reading of "slower at two"
# was taken beside five other processes. A grid sets each job's threads itself (cores / jobs).
# 3000 steps x 32 windows at ~38 samples/s (one thread, a quiet day of 2026-12-16).
# lr 1e-3: at 5e-4 x 1,200 steps a policy trained on two tasks fell to 30 % on PushCube where
# the same network trained on PushCube alone reached 86 % (docs/models.md, "Two tasks at mini").
description: Small ARPS policy (width 64, 4 video layers, l = 2) trained for ~45 minutes on 2 cores.
model:
  width: 64
  head_dim: 16
  mlp_ratio: 4.0
  video_layers: 4
  extract_layer: mid
  dct_keep: 4
  num_state_tokens: 32
  state_width: 64
  predictor_blocks: 3
  head_width: 64
  action_width: 64
  action_layers: 4
  text_dim: 256
train:
  steps: 3000
  batch_size: 32
  lr: 1.0e-3
  threads: 2
  ckpt_every: 100     # ~4 min of a one-core training here: a kill loses little (14 MB per save)
  log_every: 50
