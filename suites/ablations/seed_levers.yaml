# Recipe levers against the seed-to-seed spread of the ARPS default at `quick`. Training is
# deterministic for a seed, so the seed is the only source of run-to-run variation, and the
# default's in-domain success on PushCube spreads over 56-96 % across seeds (SD 12-16 points,
# docs/models.md "Training seeds") while conv BC's spreads over 84-94 %. Each lever row differs
# from the default in one recipe switch; every row is trained on five seeds, on the same
# demonstrations and teacher, and evaluated on the same in-domain episodes, so the table's
# seed-level interval and Welch test compare the spreads and the means. The lever is meant for
# the whole ARPS family; conv BC is here as the reference spread.
#
#   perturbation-suite run suites/ablations/seed_levers.yaml           # every row, five seeds
#   perturbation-suite run suites/ablations/seed_levers.yaml --only default,zero_out
#   perturbation-suite run suites/ablations/seed_levers.yaml --only default,batch_32,steps_2800
#   perturbation-suite run suites/ablations/seed_levers.yaml --only batch_8,conv_bc_batch_8,blind_batch_8
#
# Measured (results/seed-levers, seeds 0-4 unless said): zero_out does not narrow the spread
# (SD 11.7 vs 13.7 points, mean 70.8 vs 76.0 %); steps_2800 does (SD 4.2, mean 94.0 %: Welch
# p = 0.040, Brown-Forsythe p = 0.047); batch_32 falls to 24 % on seed 0 (its other seeds not
# run): at quick the recipe is limited by its number of updates. batch_8 (the updates of
# steps_2800 in the default's time): SD 8.6, mean 89.2 % (Welch p = 0.11 against the default).
# conv_bc: SD 5.4, mean 88.8 %; conv_bc_batch_8: SD 3.2, mean 90.0 %; blind_batch_8: mean 20.8 %.
#
# Cost on the 2-core CPU machine: a `quick` ARPS training took 4-13 minutes (docs/performance.md),
# an in-domain evaluation (50 episodes) 1-2 minutes; ten ARPS trainings are one to two hours.
description: Recipe levers against the ARPS default's seed-to-seed spread at quick (in-domain, five seeds).

suite: suites/quick_push.yaml
profile: quick

seeds:
  quick: [0, 1, 2, 3, 4]
  mini: [0, 1, 2]

demos:
  episodes_per_task: {quick: 100, mini: 300}
  workers: 2

train: {}

eval:
  workers: 1
  categories: [in_domain]   # the spread in-domain is the question
  clean_arm: false

defaults:
  # The recipe the levers were measured against: 16 windows x 1,400 steps, the quick profile
  # of 2026-12-17/18. Pinned here so that the rows keep their meaning now that the profile
  # trains 2,800 steps (the steps_2800 row, adopted from this grid's evidence). The pin holds
  # at every profile: this grid studies the quick recipe.
  steps: 1400
  batch_size: 16
  interface: arps
  teacher: jepa-mini
  num_state_tokens: 32
  extract_layer: mid
  future_target: both
  state_loss: both
  detach_predictor_input: false
  video_loss_weight: 1.0

axes:
  recipe:
    # The action expert's output layer starts at zero (diffusion transformers' practice): early
    # updates shape the readout before they reach the features.
    - {name: zero_out, action_out_init: zero}
    # Twice the windows per step in the same number of samples (the pinned 16 x 1,400), so about the
    # same time: a less noisy gradient with half the updates.
    - {name: batch_32, batch_size: 32, steps: 700}
    # Twice the schedule at the pinned batch of 16 (1,400 steps): twice the time; whether the
    # seeds that stop early at 1,400 catch up. The quick profile since adopted it.
    - {name: steps_2800, steps: 2800}
    # Half the windows per step and twice the updates in the same number of samples: about the
    # same time as the default (a step's cost is proportional to its windows at quick), with the
    # updates of steps_2800.
    - {name: batch_8, batch_size: 8, steps: 2800}

baselines:
  - {name: conv_bc, axis: reference, architecture: conv_bc, teacher: none}
  # conv BC and its blind control on the recipe of batch_8, so that a recipe adopted for the ARPS
  # family is measured for the references too.
  - {name: conv_bc_batch_8, axis: reference, architecture: conv_bc, teacher: none, batch_size: 8, steps: 2800}
  - {name: blind_batch_8, axis: reference, architecture: conv_bc, blind: true, teacher: none, batch_size: 8, steps: 2800}
