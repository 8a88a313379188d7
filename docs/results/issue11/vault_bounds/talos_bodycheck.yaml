# Talos with pelvis, hip, thigh and shank spheres added (a check of the vault, docs/results/robots.md;
# not a product robot: copy it to config/robots/ to run `tocsd bench support --robot talos_bodycheck`).
# Talos (PAL Robotics) from example-robot-data. Paths are relative to the example-robot-data
# share directory, which is searched for at run time (see tocsd_ros/core/robot.py; format: README "Robots").
name: talos_bodycheck
urdf: robots/talos_data/robots/talos_reduced.urdf
srdf: robots/talos_data/srdf/talos.srdf
reference_posture: half_sitting
# Order matters: end-effector i is bit i of a contact code. surface_kinds: the kinds of surface
# (config/environments: kind) each may touch when a surface does not list end-effectors itself.
end_effectors:
  - {name: left_foot, frame: left_sole_link, contact: point, surface_kinds: [ground, wall]}
  - {name: right_foot, frame: right_sole_link, contact: point, surface_kinds: [ground, wall]}
  - {name: left_hand, frame: gripper_left_base_link, contact: point, surface_kinds: [rail, wall]}
  - {name: right_hand, frame: gripper_right_base_link, contact: point, surface_kinds: [rail, wall]}
# Spheres kept out of solids at the nodes and between them (frame origin + offset in the frame).
# A sphere of an end-effector's limb may touch the surface that end-effector is in contact with.
collision_spheres:
  - {name: left_knee, frame: leg_left_4_link, radius: 0.07}
  - {name: right_knee, frame: leg_right_4_link, radius: 0.07}
  - {name: left_ankle, frame: leg_left_6_link, radius: 0.07, end_effector: left_foot}
  - {name: right_ankle, frame: leg_right_6_link, radius: 0.07, end_effector: right_foot}
  - {name: left_fingers, frame: gripper_left_inner_double_link, radius: 0.05, end_effector: left_hand}
  - {name: right_fingers, frame: gripper_right_inner_double_link, radius: 0.05, end_effector: right_hand}
  - {name: pelvis, frame: base_link, radius: 0.15, offset: [0.0, 0.0, -0.2]}
  - {name: left_hip, frame: leg_left_3_link, radius: 0.09}
  - {name: right_hip, frame: leg_right_3_link, radius: 0.09}
  - {name: left_thigh, frame: leg_left_3_link, radius: 0.08, offset: [0.0, 0.0, -0.19]}
  - {name: right_thigh, frame: leg_right_3_link, radius: 0.08, offset: [0.0, 0.0, -0.19]}
  - {name: left_shank, frame: leg_left_4_link, radius: 0.07, offset: [0.0, 0.0, -0.16]}
  - {name: right_shank, frame: leg_right_4_link, radius: 0.07, offset: [0.0, 0.0, -0.16]}
meshes: visual
# Talos is not built to jump; 0.2 m (flights up to 0.40 s) is above every flight of its feasible
# candidates measured here (the longest: 0.388 s, handrails).
max_jump_height: 0.2
