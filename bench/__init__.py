"""arps-bench harness: suites, perturbed ManiSkill3 environments, experts, data, training,
rollouts, the results store, orchestration and reports."""

__version__ = "0.1.0"
