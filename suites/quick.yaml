# Generated structure, hand-edited values. See docs/suites.md for every parameter and its range.
name: quick
description: 'Small suite for tests and the embedded default: two tasks, one level (L3) per category, a handful
  of variants.'
seed: 0
cameras:
  third_person:
    width: 64
    height: 64
  wrist:
    width: 64
    height: 64
tasks:
  PickCube-v1:
    instruction: pick up the red cube and lift it to the green target
    max_episode_steps: 40
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - grab the red block and raise it to the green marker
      - take the red cube and lift it up to the green point
      reordered:
      - to the green target, lift the red cube after picking it up
      - 'the red cube: pick it up and bring it to the green target'
      verbose:
      - please carefully reach for the red cube on the table, grasp it and lift it until it reaches the green target
      - move the gripper to the red cube, close it around the cube and carry the cube up to the green target
      indirect:
      - the red cube belongs where the green target is floating
      - the green target is waiting for the red cube to be held there
      terse:
      - red cube to green target
      - lift red cube
  PushCube-v1:
    instruction: push the blue cube to the red and white target
    max_episode_steps: 40
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - shove the blue block to the red and white bullseye
      - slide the blue cube onto the red and white target
      reordered:
      - to the red and white target, push the blue cube
      - the red and white target is where you push the blue cube
      verbose:
      - please move the gripper behind the blue cube and push it forward along the table until it sits on the red
        and white target
      - without lifting it, slide the blue cube over the table surface onto the red and white target
      indirect:
      - the blue cube should end up on the red and white target
      - the red and white target looks empty without the blue cube on it
      terse:
      - blue cube to target
      - push blue cube
in_domain:
  episodes: 4
  seed_start: 0
  train_seed_start: 1000000
categories:
  camera:
    variants_per_level: 1
    levels:
    - level: 3
      azimuth_deg: 35
      elevation_deg: 15
      distance_scale: 1.5
      yaw_deg: 6
      pitch_deg: 6
      fov_deg: 10
  robot:
    variants_per_level: 1
    levels:
    - level: 3
      joint_offset_norm: 0.3
  language:
    variants_per_level: 1
    levels:
    - level: 3
      style: verbose
  light:
    variants_per_level: 1
    levels:
    - level: 3
      ambient: 0.1
      intensity: 0.4
      direction_deg: 50
      color_shift: 0.4
      shadows: true
  background:
    variants_per_level: 1
    levels:
    - level: 3
      table_texture: checker
      floor_texture: noise
      color_distance: 0.6
  noise:
    variants_per_level: 1
    levels:
    - level: 3
      kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 3
  layout:
    variants_per_level: 1
    levels:
    - level: 3
      target_displacement_cm: 3
      distractors: 3
