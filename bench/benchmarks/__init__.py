"""Speed benchmarks that print figures: the simulator and rollouts (`sim`) and the ablation
table over a synthetic store (`report`).

May import any stage; nothing imports it but the `benchmark` command.
"""
