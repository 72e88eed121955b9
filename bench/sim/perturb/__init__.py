"""The seven perturbation categories. `scene.py` builds them into ManiSkill scenes (camera, robot,
light, background, layout); `noise.py` corrupts observations; language rewrites are resolved in
the suite. Everything is driven by a Variant's resolved parameters and seeds."""
