# The ARPS ablation grid (Tables 4 and 9 of the ARPS report): the default ARPS configuration, then
# one change at a time from it along each axis, the Fast-WAM-style baseline and the scripted-expert
# oracle. `perturbation-suite run suites/ablations/arps.yaml` trains and evaluates every row;
# `perturbation-suite table` writes the table. docs/orchestration.md describes every field.
#
# Row names follow the report's; `report_row` names the report row a row stands in for where the
# two differ (offline teachers replace the published ones, layer `last` replaces layer 30).
description: ARPS ablations, one switch at a time from the default.

suite: suites/quick_push.yaml   # overridden by --suite
profile: quick             # overridden by --profile (quick | mini | paper)

# Training seeds; every trained row is trained and evaluated once per seed, and the table pools
# a row's seeds (mean of per-seed rates, t-interval and Welch test over seeds). Seeds of one
# recipe differ by more than most single switches do, so a row with one seed says something
# about that checkpoint only. `run --seeds 3,4,5` (`make ablation-table SEEDS=3,4,5`) replaces
# them, e.g. for a replication on a disjoint seed set.
seeds:
  quick: [0, 1, 2]
  mini: [0, 1]
  paper: [0, 1, 2]

# Scripted-expert demonstrations collected once per profile and shared by every trained row.
demos:
  episodes_per_task: {quick: 100, mini: 100, paper: 200}
  workers: 2

# The rows a profile runs when `--only` is not given (`--only all` runs every row). The embedded
# default (`make ablation-table`: quick profile, suites/quick_push.yaml, sized for 35 minutes on
# two cores) chooses seeds over rows: three seeds each of the ARPS default, the plain conv BC and
# its blind control, and the scripted oracle (28 min 43 s from a clean clone at 0fb61bf on an
# Intel Xeon host; ARPS trainings 9-10 min each there, about 2.5x that on the AMD EPYC host).
# Each more ARPS-family row (fast_wam, an ablation) costs three trainings, about 15 more minutes
# on two cores: `--only default,fast_wam,conv_bc,blind,oracle` adds the Fast-WAM-style baseline.
# Fewer steps per row left every row at the blind control's level
# (docs/journal/2026-12-16-policies-see.md). mini and paper run the whole grid.
rows:
  quick: [default, conv_bc, blind, oracle]

# The grid's training budget per profile, in place of the profile's own (`steps`, `batch_size`,
# `lr`, `snapshot_every`), e.g. `train: {quick: {steps: 500}}` for a fast smoke run.
train: {}

eval:
  workers: 1          # rollout processes per evaluation job
  categories: null    # null: in-domain and every category of the suite
  clean_arm: true     # also roll out each variant's clean twin (paired comparisons)

# The default ARPS configuration. The report's default teacher is V-JEPA2; it needs published
# weights, so the grid uses `jepa-mini`, a small video-JEPA teacher trained offline on the demos,
# in its place (set `teacher: vjepa2` with local weights for the published one).
defaults:
  interface: arps
  teacher: jepa-mini
  num_state_tokens: 32        # M, split evenly over the horizons h = 1, 2
  extract_layer: mid          # half depth (the report's l = 15 of 30)
  future_target: both         # h = {1, 2}
  state_loss: both            # absolute + temporal difference
  detach_predictor_input: false
  video_loss_weight: 1.0

# axis -> variants; each variant is a row name plus the switches it changes from the defaults.
axes:
  teacher:
    - {name: teacher_none, teacher: none}
    - {name: teacher_dino-mini, teacher: dino-mini, report_row: teacher_dinov2}
    - {name: teacher_geom-mini, teacher: geom-mini, report_row: teacher_vggt}
  state_capacity:
    - {name: states_16, num_state_tokens: 16}
    - {name: states_64, num_state_tokens: 64}
    - {name: states_128, num_state_tokens: 128}
  extraction_layer:
    - {name: layer_1, extract_layer: 1}
    - {name: layer_last, extract_layer: last, report_row: layer_30}
  future_target:
    - {name: present_only, future_target: present}
    - {name: near_future_only, future_target: near}
  state_loss:
    - {name: delta_only, state_loss: delta}
    - {name: absolute_only, state_loss: abs}
  gradient:
    - {name: detach_video, detach_predictor_input: true}
  objective:
    - {name: no_video_loss, video_loss_weight: 0.0}
  interface:
    - {name: jepa_dense, interface: jepa_dense}

# Cartesian products of axes (each combination becomes a row named `a+b`), e.g.
#   products: [[teacher, state_capacity]]
products: []

# Reference rows trained on the same demonstrations: the plain convolutional BC policy (the
# floor a world-action model must beat) and its blind control (no images: what proprio and the
# instruction alone achieve). The table compares every trained row with both.
baselines:
  - {name: fast_wam, axis: baseline, interface: fast_wam, teacher: none}
  - {name: conv_bc, axis: reference, architecture: conv_bc, teacher: none}
  - {name: blind, axis: reference, architecture: conv_bc, blind: true, teacher: none}
  - {name: oracle, axis: reference, policy: expert}   # the scripted expert, no training
