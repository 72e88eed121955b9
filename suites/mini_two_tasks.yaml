# The mini robustness suite (suites/ablations/mini_robustness.yaml): PickCube-v1 and PushCube-v1 at
# 64 px, the tasks and instructions of suites/quick.yaml (the data on which the `mini` recipe met
# its in-domain bar: 98 % PushCube, 74 % PickCube at replan 4), 50 in-domain episodes per task and
# the seven categories of suites/quick_push.yaml at levels 2 and 4 with 5 variants each: 70
# perturbed variants per task, each rolled out beside its clean twin.
name: mini_two_tasks
description: 'Mini robustness suite: PickCube-v1 and PushCube-v1, 50 in-domain episodes and 70 perturbed variants per task (seven categories at levels 2 and 4).'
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
