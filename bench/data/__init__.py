"""Demonstrations: collection with the scripted experts, the episode files, the train/val
split, the training windows (`demos`) and the clip timeline shared with teachers and models.

May import `bench.core`, `bench.suite`, `bench.tasks`, `bench.policies.protocol` and, inside the
collection functions, `bench.sim`.
"""
