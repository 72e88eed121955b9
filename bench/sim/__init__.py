"""The simulator side: a suite variant made into a ManiSkill3 scene, its observations, the
perturbations applied in the scene and to images, the rollout engine and side-by-side previews.

May import `bench.core`, `bench.suite`, `bench.tasks` and `bench.policies.protocol` (the
observation type); imports ManiSkill / SAPIEN / torch at module level only in `env` and `robot`.
"""
