# The embedded default of `make ablation-table`: PushCube-v1 alone at 64 px, 50 in-domain episodes
# and 10 perturbed variants per category (levels 2 and 4, 5 variants each: 70 perturbed episodes),
# sized so that a table row's Total can detect a 25-point paired difference from the default
# within the 35 minutes of the embedded run. One task: at the quick training budget every learned
# policy (the plain conv BC included) is at its floor on PickCube-v1 (docs/overview.md, "The embedded
# default"), so its episodes would spend half of the evaluation time and show no difference.
# suites/quick.yaml (two tasks, one level) is the small suite of the tests and smoke runs.
name: quick_push
description: 'Embedded default: PushCube-v1, 50 in-domain episodes, seven categories at levels 2 and 4 (5 variants each).'
seed: 0
cameras:
  third_person:
    width: 64
    height: 64
  wrist:
    width: 64
    height: 64
tasks:
  PushCube-v1:
    instruction: push the blue cube to the goal region
    max_episode_steps: 40
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - shove the blue block to the target area
      - slide the blue cube onto the goal zone
      reordered:
      - to the goal region, push the blue cube
      - the goal region is where you push the blue cube
      verbose:
      - please move the gripper behind the blue cube and push it forward along the table until it sits on the goal
        region
      - without lifting it, slide the blue cube over the table surface into the goal region
      indirect:
      - the blue cube should end up on the goal region
      - the goal region looks empty without the blue cube on it
      terse:
      - blue cube to goal
      - push blue cube
in_domain:
  episodes: 50
  seed_start: 0
  train_seed_start: 1000000
categories:
  camera:
    variants_per_level: 5
    levels:
    - level: 2
      azimuth_deg: 20
      elevation_deg: 10
      distance_scale: 1.3
      yaw_deg: 4
      pitch_deg: 4
      fov_deg: 5
    - level: 4
      azimuth_deg: 50
      elevation_deg: 20
      distance_scale: 1.75
      yaw_deg: 8
      pitch_deg: 8
      fov_deg: 15
  robot:
    variants_per_level: 5
    levels:
    - level: 2
      joint_offset_norm: 0.2
    - level: 4
      joint_offset_norm: 0.4
  language:
    variants_per_level: 5
    levels:
    - level: 2
      style: reordered
    - level: 4
      style: indirect
  light:
    variants_per_level: 5
    levels:
    - level: 2
      ambient: 0.6
      intensity: 1.6
      direction_deg: 35
      color_shift: 0.25
      shadows: true
    - level: 4
      ambient: 1.0
      intensity: 2.5
      direction_deg: 65
      color_shift: 0.6
      shadows: false
  background:
    variants_per_level: 5
    levels:
    - level: 2
      table_texture: stripes
      floor_texture: solid
      color_distance: 0.5
    - level: 4
      table_texture: noise
      floor_texture: checker
      color_distance: 0.8
  noise:
    variants_per_level: 5
    levels:
    - level: 2
      kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 2
    - level: 4
      kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 4
  layout:
    variants_per_level: 5
    levels:
    - level: 2
      target_displacement_cm: 2
      distractors: 2
    - level: 4
      target_displacement_cm: 4
      distractors: 4
