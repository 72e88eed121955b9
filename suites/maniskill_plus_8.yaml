# Generated structure, hand-edited values. See docs/suites.md for every parameter and its range.
name: maniskill_plus_8
description: 'LIBERO-Plus-style suite on eight ManiSkill3 tabletop tasks: in-domain split and seven perturbation
  categories at five graded levels.'
seed: 0
cameras:
  third_person:
    width: 128
    height: 128
  wrist:
    width: 128
    height: 128
tasks:
  PickCube-v1:
    instruction: pick up the red cube and lift it to the green target
    max_episode_steps: 80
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
    max_episode_steps: 60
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
  PullCube-v1:
    instruction: pull the blue cube back to the red and white target
    max_episode_steps: 60
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - drag the blue block back to the red and white bullseye
      - draw the blue cube toward the red and white target
      reordered:
      - back to the red and white target, pull the blue cube
      - the red and white target is where you pull the blue cube back to
      verbose:
      - please reach beyond the blue cube and pull it back along the table toward the robot until it is on the red
        and white target
      - place the gripper on the far side of the blue cube and drag it back onto the red and white target
      indirect:
      - the blue cube should come back to rest on the red and white target
      - the red and white target behind the blue cube needs the cube on it
      terse:
      - pull blue cube
      - blue cube back to target
  StackCube-v1:
    instruction: stack the red cube on top of the green cube
    max_episode_steps: 120
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - put the red block on top of the green block
      - place the red cube onto the green cube
      reordered:
      - on top of the green cube, stack the red cube
      - the green cube gets the red cube stacked on top
      verbose:
      - please pick up the red cube, carry it over the green cube and set it down gently on top of it
      - grasp the red cube, lift it above the green cube and release it so that it rests on the green cube
      indirect:
      - the green cube should end up under the red cube
      - a tower with the red cube above the green cube is wanted
      terse:
      - red on green
      - stack red cube
  PlaceSphere-v1:
    instruction: put the blue ball into the small white bin
    max_episode_steps: 50
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - drop the blue sphere into the little white tray
      - place the blue ball in the small white box
      reordered:
      - into the small white bin, put the blue ball
      - the small white bin is where the blue ball goes
      verbose:
      - please pick up the blue ball from the table, carry it over the small white bin and let go of it so that
        it rests inside
      - grasp the blue ball, lift it above the small white bin, lower it in and open the gripper
      indirect:
      - the blue ball should end up resting inside the small white bin
      - the small white bin is empty until the blue ball is in it
      terse:
      - blue ball in bin
      - ball into bin
  StackPyramid-v1:
    instruction: put the red cube next to the green cube and the blue cube on top of both
    max_episode_steps: 150
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - set the red block beside the green block, then rest the blue block across them
      - place the red cube against the green cube and stack the blue cube over the pair
      reordered:
      - the blue cube goes on top of the red and green cubes, once the red cube is next to the green one
      - on top of both, the blue cube; next to the green cube, the red cube
      verbose:
      - please pick up the red cube and set it down right beside the green cube, then pick up the blue cube and
        place it so that it rests on both of them
      - first carry the red cube next to the green cube, then lift the blue cube and lower it onto the two cubes
        so that it bridges them
      indirect:
      - 'a small pyramid is wanted: red and green cubes side by side with the blue cube on top'
      - the blue cube should end up resting on the red and green cubes
      terse:
      - build a pyramid
      - red beside green, blue on top
  PokeCube-v1:
    instruction: push the blue peg so that it pokes the red cube onto the red and white target
    max_episode_steps: 60
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - shove the blue stick so that it nudges the red block onto the red and white bullseye
      - use the blue peg to push the red cube onto the red and white target
      reordered:
      - onto the red and white target, poke the red cube with the blue peg
      - the red cube goes onto the red and white target, pushed by the blue peg
      verbose:
      - please line the blue peg up with the red cube, then push the peg forward so that its tip drives the cube
        onto the red and white target
      - without touching the red cube yourself, slide the blue peg into it and keep going until the cube sits on
        the red and white target
      indirect:
      - the red cube should end up on the red and white target, moved by the blue peg
      - the blue peg is the tool that gets the red cube onto the red and white target
      terse:
      - poke red cube to target
      - peg pushes cube
  LiftPegUpright-v1:
    instruction: stand the red and blue peg upright on the table
    max_episode_steps: 80
    control_mode: pd_ee_delta_pos
    language_bank:
      synonym:
      - set the red and blue stick up on its end
      - make the red and blue peg stand up straight on the table
      reordered:
      - upright on the table, stand the red and blue peg
      - on its end on the table is where the red and blue peg should stand
      verbose:
      - please grasp the red and blue peg lying on the table near one end and tip it up until it stands vertically
        on its other end
      - lift one end of the red and blue peg and swing it over the other end so that the peg ends up standing upright
        on the table
      indirect:
      - the red and blue peg should not be lying flat on the table
      - the red and blue peg looks better standing on its end
      terse:
      - peg upright
      - stand the peg up
in_domain:
  episodes: 50
  seed_start: 0
  train_seed_start: 1000000
categories:
  camera:
    variants_per_level: 10
    levels:
    - azimuth_deg: 10
      elevation_deg: 5
      distance_scale: 1.15
      yaw_deg: 2
      pitch_deg: 2
      fov_deg: 0
    - azimuth_deg: 20
      elevation_deg: 10
      distance_scale: 1.3
      yaw_deg: 4
      pitch_deg: 4
      fov_deg: 5
    - azimuth_deg: 35
      elevation_deg: 15
      distance_scale: 1.5
      yaw_deg: 6
      pitch_deg: 6
      fov_deg: 10
    - azimuth_deg: 50
      elevation_deg: 20
      distance_scale: 1.75
      yaw_deg: 8
      pitch_deg: 8
      fov_deg: 15
    - azimuth_deg: 70
      elevation_deg: 30
      distance_scale: 2.0
      yaw_deg: 10
      pitch_deg: 10
      fov_deg: 20
  robot:
    variants_per_level: 10
    levels:
    - joint_offset_norm: 0.1
    - joint_offset_norm: 0.2
    - joint_offset_norm: 0.3
    - joint_offset_norm: 0.4
    - joint_offset_norm: 0.5
  language:
    variants_per_level: 10
    levels:
    - style: synonym
    - style: reordered
    - style: verbose
    - style: indirect
    - style: terse
  light:
    variants_per_level: 10
    levels:
    - ambient: 0.2
      intensity: 0.7
      direction_deg: 20
      color_shift: 0.1
      shadows: true
    - ambient: 0.6
      intensity: 1.6
      direction_deg: 35
      color_shift: 0.25
      shadows: true
    - ambient: 0.1
      intensity: 0.4
      direction_deg: 50
      color_shift: 0.4
      shadows: true
    - ambient: 1.0
      intensity: 2.5
      direction_deg: 65
      color_shift: 0.6
      shadows: false
    - ambient: 0.05
      intensity: 0.2
      direction_deg: 80
      color_shift: 0.8
      shadows: false
  background:
    variants_per_level: 10
    levels:
    - table_texture: solid
      floor_texture: solid
      color_distance: 0.3
    - table_texture: stripes
      floor_texture: solid
      color_distance: 0.5
    - table_texture: checker
      floor_texture: noise
      color_distance: 0.6
    - table_texture: noise
      floor_texture: checker
      color_distance: 0.8
    - table_texture: wood
      floor_texture: stripes
      color_distance: 1.0
  noise:
    variants_per_level: 10
    levels:
    - kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 1
    - kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 2
    - kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 3
    - kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 4
    - kinds:
      - gaussian_noise
      - gaussian_blur
      - motion_blur
      - fog
      - jpeg
      severity: 5
  layout:
    variants_per_level: 10
    levels:
    - target_displacement_cm: 1
      distractors: 1
    - target_displacement_cm: 2
      distractors: 2
    - target_displacement_cm: 3
      distractors: 3
    - target_displacement_cm: 4
      distractors: 4
    - target_displacement_cm: 5
      distractors: 5
