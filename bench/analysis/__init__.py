"""The state analyses of the ARPS report: what the action expert's context Z_t encodes.

- `states`: a forward hook on the policy's interface that reads (or perturbs) Z_t at inference;
- `neighbours`: nearest neighbours in state space and the cosine of their future trajectories;
- `invariance`: clean vs re-rendered (light, background) and corrupted states of one sim state;
- `noise`: Gaussian noise added to Z_t at inference, closed-loop success per dose;
- `output`: the Markdown / CSV table and PNG plots.

`bench.analysis.analyze.analyze` runs them for several checkpoints side by side.
"""
