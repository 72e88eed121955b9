# A small ablation grid (examples/small_grid/README.md; every field: docs/orchestration.md): the
# default ARPS configuration without a teacher, one switch changed from it (16 state tokens
# instead of 32) and the scripted-expert oracle, on suites/quick.yaml's in-domain episodes, at a
# tiny training budget. It shows the machinery (collect once, train each row, evaluate, table),
# not a result: 30 training steps teach a policy nothing.
description: a small ARPS grid, one switch from the default, at a tiny budget

suite: suites/quick.yaml   # looked up in the current directory, then above this file
profile: quick

seeds:
  quick: [0]

demos:
  episodes_per_task: {quick: 2}   # scripted-expert demonstrations per task, shared by every row
  workers: 1

# In place of the quick profile's 2,800 steps: enough to run every stage, not to learn.
train:
  quick: {steps: 30, snapshot_every: 0}

eval:
  workers: 1
  categories: [in_domain]   # null: in-domain and every category of the suite
  clean_arm: false          # perturbed variants' clean twins (none here: in-domain only)

defaults:
  interface: arps
  teacher: none             # no offline teacher to train first (jepa-mini in the shipped grid)
  num_state_tokens: 32

axes:
  state_capacity:
    - {name: states_16, num_state_tokens: 16}

baselines:
  - {name: oracle, axis: reference, policy: expert}   # the scripted expert, no training
