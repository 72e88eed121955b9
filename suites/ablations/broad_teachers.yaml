# The report's teacher rows again, with teachers pretrained on more than the demonstrations. Every
# teacher of suites/ablations/arps.yaml is trained on the same 100 PushCube demonstrations the
# policy trains on, so it can only re-encode what the policy's own data holds; the report's
# default teacher (V-JEPA 2) is pretrained on far broader video. Here the default's teacher is
# `jepa-broad`: the same small video JEPA, pretrained on a corpus of the seven other built-in
# tasks (scripted experts, noisy experts and exploratory motion under camera, light, table/floor
# and distractor randomisation, no PushCube episode and no value of a level of the suite:
# `perturbation-suite corpus`, docs/teachers.md). The run plans the corpus, pretrains the broad
# teachers on it, caches them on the demonstrations and trains every row.
#
# The `default` row (jepa-broad) is what `table --reference` compares every row with, the
# report's V-JEPA 2 default; `teacher_none` and `teacher_dino-broad` (DINOv2) are the report's
# teacher rows against it; `teacher_jepa-mini` is the own-demo default of arps.yaml beside them.
description: The teacher rows with broad teachers (pretrained on a corpus of the other tasks).

suite: suites/quick_push.yaml   # overridden by --suite; the corpus keeps clear of its levels
profile: quick

# Six training seeds per row: a teacher verdict rests on seed-level intervals (the published
# default moved by more than most switches between seed sets 0-2 and 3-5).
seeds:
  quick: [0, 1, 2, 3, 4, 5]
  mini: [0, 1, 2]
  paper: [0, 1, 2]

demos:
  episodes_per_task: {quick: 100, mini: 100, paper: 200}
  workers: 2

train: {}

eval:
  workers: 1
  categories: null
  clean_arm: true

# The ARPS default of arps.yaml with the broad video teacher.
defaults:
  interface: arps
  teacher: jepa-broad
  num_state_tokens: 32
  extract_layer: mid
  future_target: both
  state_loss: both
  detach_predictor_input: false
  video_loss_weight: 1.0

axes:
  teacher:
    - {name: teacher_none, teacher: none}
    - {name: teacher_dino-broad, teacher: dino-broad, report_row: teacher_dinov2}
    # The own-demo default (arps.yaml's `default`): beside the broad one, not a report row.
    - {name: teacher_jepa-mini, teacher: jepa-mini}

products: []
baselines: []
