# The second-task screen: the ARPS default, the plain conv BC and its blind control on one
# training seed, evaluated in-domain only (50 episodes), on a candidate task's suite
# (suites/screen/). A task serves as a second task of the ablation grid when the default learns
# it (>= 70 % in-domain) and the blind control does not (<= 30 %): only then can its visual
# categories show whether a design choice makes the images robust. The rows and the defaults are
# suites/ablations/arps.yaml's, so a chosen task's trainings are that grid's jobs too.
#
#   perturbation-suite run suites/ablations/task_screen.yaml --suite suites/screen/pick.yaml
description: Second-task screen, three rows on one seed, in-domain only.

suite: suites/screen/pull_unseen_goal.yaml   # overridden by --suite
profile: quick

seeds:
  quick: [0]

demos:
  episodes_per_task: {quick: 100, mini: 100, paper: 200}
  workers: 2

rows:
  quick: [default, conv_bc, blind]

train: {}

eval:
  workers: 1
  categories: [in_domain]
  clean_arm: true

# suites/ablations/arps.yaml's defaults.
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
  - {name: conv_bc, axis: reference, architecture: conv_bc, teacher: none}
  - {name: blind, axis: reference, architecture: conv_bc, blind: true, teacher: none}
