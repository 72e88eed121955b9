# RollBall-v1 through the task adapter examples/custom_task/roll_ball.py (named by import
# path below), with suites/quick.yaml's cameras and categories: level 3 of each, one variant.
# Run from the repository root (examples/custom_task/README.md).
name: custom_task
description: suites/quick.yaml on RollBall-v1, a ManiSkill task brought by its adapter
seed: 0
cameras:
  third_person:
    width: 64
    height: 64
  wrist:
    width: 64
    height: 64
tasks:
  RollBall-v1:
    adapter: examples.custom_task.roll_ball:ROLL_BALL
    max_episode_steps: 40
in_domain:
  episodes: 2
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
