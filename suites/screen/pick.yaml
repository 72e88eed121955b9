# The second-task screen: suites/quick_push.yaml's design (64 px, 50 in-domain episodes, the
# seven categories at levels 2 and 4, 5 variants each) on PickCube-v1.
# Screened with `run suites/ablations/arps.yaml --suite THIS --only default,conv_bc,blind --seeds 0`.
name: screen_pick
description: 'Second-task screen: PickCube-v1 with quick_push''s categories.'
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
    control_mode: pd_ee_delta_pos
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
