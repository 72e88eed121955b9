# paper: the report's sizes, documented and shape-checked (tests/test_models_paper.py builds it on
# the meta device), not trained here. Video expert shaped like Wan2.2-TI2V-5B's DiT (width 3072,
# 24 heads of 128, FFN 14336, 30 layers, 48 latent channels); a 1B-parameter action expert;
# l = 15 of 30; M = 32; 3 predictor blocks; state width = teacher width = 1024.
description: The ARPS report's scale (not trainable on a CPU).
model:
  width: 3072
  head_dim: 128
  mlp_ratio: 4.6667
  video_layers: 30
  extract_layer: 15
  dct_keep: 4
  num_state_tokens: 32
  state_width: 1024
  predictor_blocks: 3
  head_width: 1024
  action_width: 1536
  action_layers: 26
  text_dim: 256
train:
  steps: 30000
  batch_size: 256
  lr: 1.0e-4
  threads: 16
  ckpt_every: 1000
  log_every: 50
