"""Policy training: the training configuration and loop (`trainer`), the scale profiles and
the image augmentation of the recipe.

May import `bench.core`, `bench.data`, `bench.teachers` (the field cache),
`bench.analysis.sensitivity` (logged at snapshots) and `models`. Knows nothing of the simulator
or the results store.
"""
