# The robustness question at the scale where the policies learn: does an ARPS-family design keep
# its success under camera, robot, language, light, background, noise and layout perturbations
# better than the alternatives? `perturbation-suite run suites/ablations/mini_robustness.yaml`
# trains the ARPS default, the Fast-WAM-style baseline, the plain conv BC and its blind control
# on the `mini` recipe and data that met the in-domain bar (PickCube-v1 + PushCube-v1, 300 demos
# per task, 64 px, replan 4), and evaluates each seed on suites/mini_two_tasks.yaml: 50 in-domain
# episodes and 70 perturbed variants with their clean twins per task. The three image rows are
# trained a second time with colour jitter (`augment_color: 0.5`; the `augmentation` axis), the
# remedy measured for conv BC at `quick` against a shared cause of the light and background drops
# (one lighting and one table in every demonstration; docs/models.md); the blind control reads no
# image, so jitter cannot change it. Every job is keyed by the hash of its inputs, so an
# interrupted run continues where it stopped.
#
# Cost on the 2-core CPU machine: a `mini` ARPS or Fast-WAM-style training took 50-52 minutes
# beside other jobs on 2026-12-16 (3,000 steps x 32 windows at ~31 samples/s; docs/journal/
# 2026-12-16-mini-pickcube.md) and 1 h 50 min - 2 h 14 min on the slower 2026-12-17, conv BC
# 10-19 minutes. Each evaluation is 380 episodes (100 in-domain, 140 perturbed,
# 140 clean twins). With two seeds per trained row the grid is several hours of the two cores;
# `--jobs` and `--executor ray` spread it over more, and `--device cuda` trains on a GPU.
description: Mini robustness grid - ARPS, Fast-WAM-style, conv BC (each also with colour jitter) and blind on two tasks.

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

# The four families, then their colour-jitter twins (`--only default,fast_wam,conv_bc,blind`
# for the first four alone).
rows:
  mini: [default, fast_wam, conv_bc, blind, augmentation]
  quick: [default, fast_wam, conv_bc, blind, augmentation]

train: {}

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

# Colour jitter in training, every image family alike; each row differs from its plain twin in
# this switch alone.
axes:
  augmentation:
    - {name: color_jitter, augment_color: 0.5}
products: []

baselines:
  - {name: fast_wam, axis: baseline, interface: fast_wam, teacher: none}
  - {name: conv_bc, axis: reference, architecture: conv_bc, teacher: none}
  - {name: blind, axis: reference, architecture: conv_bc, blind: true, teacher: none}
  - {name: fast_wam_color, axis: augmentation, interface: fast_wam, teacher: none, augment_color: 0.5}
  - {name: conv_bc_color, axis: augmentation, architecture: conv_bc, teacher: none, augment_color: 0.5}
