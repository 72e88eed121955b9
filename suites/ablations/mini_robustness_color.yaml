# The mini robustness grid with colour jitter in training: every image row of
# suites/ablations/mini_robustness.yaml (the ARPS default, Fast-WAM-style, conv BC) trained with
# `augment_color: 0.5` (brightness, contrast, saturation and per-channel gains per view of each
# window; docs/models.md) on the same demonstrations, teacher and seeds, and evaluated on the same
# episodes. The blind control reads no image, so jitter cannot change it; it is left out, and the
# plain grid's blind rows are the control. Give this grid its own results store (`--results`),
# so that its rows are compared with the plain grid's, not mistaken for them; with the plain
# grid's `--work` directory the demonstrations and the teacher are reused, not redone.
description: Mini robustness grid with colour jitter - ARPS, Fast-WAM-style and conv BC.

suite: suites/mini_two_tasks.yaml
profile: mini

# Two seeds of every trained row (the table pools them, docs/orchestration.md); `--seeds 0,1,2`
# adds a third.
seeds:
  mini: [0, 1]
  quick: [0, 1]

demos:
  episodes_per_task: {mini: 300, quick: 100}
  workers: 2

rows:
  mini: [conv_bc, default, fast_wam]
  quick: [conv_bc, default, fast_wam]

# Colour jitter for every trained row: the one change against the plain grid.
train:
  mini: {augment_color: 0.5}
  quick: {augment_color: 0.5}

eval:
  workers: 1
  categories: null    # in-domain and all seven categories
  clean_arm: true     # every perturbed variant beside its clean twin
  replan: 4           # the replan at which the mini recipe met its bar (README)

# The ARPS default, as in suites/ablations/arps.yaml.
defaults:
  interface: arps
  teacher: jepa-mini
  num_state_tokens: 32
  extract_layer: mid
  future_target: both
  state_loss: both
  detach_predictor_input: false
  video_loss_weight: 1.0

axes: {}
products: []

baselines:
  - {name: fast_wam, axis: baseline, interface: fast_wam, teacher: none}
  - {name: conv_bc, axis: reference, architecture: conv_bc, teacher: none}
  - {name: blind, axis: reference, architecture: conv_bc, blind: true, teacher: none}
