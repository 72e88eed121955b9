"""The words the whole project shares, defined once: every other module imports them from here.

Pure constants (no imports beyond the standard library), so suite parsing, grid planning and
`models/` can all read them without pulling in torch or the simulator.
"""

from __future__ import annotations

# -- evaluation splits and perturbation categories --------------------------------------------
IN_DOMAIN = "in_domain"
"""The clean split: the training distribution, on held-out seeds."""
CATEGORIES = ("camera", "robot", "language", "light", "background", "noise", "layout")
"""The seven perturbation categories, in the order of every table and figure."""
EVAL_CATEGORIES = (IN_DOMAIN, *CATEGORIES)
"""What an evaluation may be restricted to (`--category`, a grid's `categories`)."""
SCENE_CATEGORIES = ("camera", "light", "background", "layout")
"""Categories whose variants rebuild the ManiSkill scene (a reconfigure), not only its state."""
COMPOSITE = "composite"
"""The category of a scene that sets several scene categories at once (its params: category ->
that category's resolved params), as the pretraining corpus does (`bench.data.corpus`); no
suite level is composite."""
APPEARANCE_CATEGORIES = ("light", "background")
"""Scene categories that change only how the scene looks: one simulator state can be rendered
both clean and perturbed (the invariance analysis compares the two)."""

# -- observations and actions -----------------------------------------------------------------
VIEWS = ("third_person", "wrist")
"""Camera names, in the order models stack them (third-person left, wrist right)."""
CHUNK = 32
"""Actions per predicted chunk (the dataset's windows, the models' action horizon)."""
REPLAN = 8
"""Actions of each chunk executed before the policy is queried again, unless a command or grid
says otherwise (LeRobot's `n_action_steps`)."""
ROBOT_PROPRIO_DIM = 15
"""Robot state: arm joints (7), TCP position (3) and quaternion (4), gripper opening (1)."""
GOAL_OBSERVATION_DIM = 3
"""The goal position (world frame) where the task observes it, zeros elsewhere."""
PROPRIO_DIM = ROBOT_PROPRIO_DIM + GOAL_OBSERVATION_DIM
"""Proprio channels: the robot state, then the observed goal position."""

# -- teachers -----------------------------------------------------------------------------------
NO_TEACHER = "none"
"""The teacher value of a policy without state supervision."""
MINI_TEACHERS = ("jepa-mini", "dino-mini", "geom-mini")
"""Offline teachers trained here on the suite's own demonstrations (`teacher-train`)."""
BROAD_TEACHERS = ("jepa-broad", "dino-broad")
"""Offline teachers of the mini shapes pretrained here on a corpus of the other tasks
(`corpus`, then `teacher-train NAME --data CORPUS`), cached on the suite's demonstrations."""
OFFLINE_TEACHERS = (*MINI_TEACHERS, *BROAD_TEACHERS)
"""Every teacher trained here (a `teacher` job before its cache)."""
PRETRAINED_TEACHERS = ("vjepa2", "dinov2", "vggt")
"""Published teachers, loaded from local weights (they cannot be trained here)."""
BASELINE_TEACHERS = ("pixels",)
"""Parameter-free fields (pooled pixels), the floor of the diagnostics."""
TEACHERS = (*PRETRAINED_TEACHERS, *MINI_TEACHERS, *BROAD_TEACHERS, *BASELINE_TEACHERS)
"""Every teacher a field can be cached for."""

# -- model switches -----------------------------------------------------------------------------
ARCHITECTURES = ("arps", "conv_bc")
"""Policy families (`models.registry`): the world-action model and the plain CNN baseline."""
INTERFACES = ("arps", "jepa_dense", "fast_wam")
"""How the action expert reads the video expert (predictive state, dense H_t^l, Fast-WAM)."""
STEMS = ("conv", "dct")
"""How the video expert embeds the current frame."""
ACTION_CONDITIONINGS = ("global", "tokens")
"""How instruction and proprio reach the action expert."""
ACTION_OUT_INITS = ("default", "zero")
"""How the action expert's output layer starts: PyTorch's default or zero (the first updates
then shape the output alone, and no random head pushes early gradients into the features)."""
FUTURE_TARGETS = {"both": (1, 2), "near": (1,), "present": (0,)}
"""Future-target name -> the latent horizons its state tokens are supervised at."""
STATE_LOSSES = ("both", "abs", "delta", "none")
"""Which alignment terms train the heads: absolute and temporal-difference, one, or neither."""
LAYER_NAMES = ("first", "mid", "last")
"""Names a config may give the extraction layer l instead of its number."""
