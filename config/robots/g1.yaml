# Unitree G1 humanoid (29 DoF, rubber hands) from example-robot-data (g1_description, BSD-3).
# The package ships no SRDF: the reference posture is defined here (knees slightly bent, soles flat on
# z = 0 with the base at 0.7846 m; checked in test/test_robots.py).
name: g1
urdf: robots/g1_description/urdf/g1_29dof_rev_1_0.urdf
reference_posture:
  base: [0.0, 0.0, 0.7846, 0.0, 0.0, 0.0, 1.0]
  joints:
    left_hip_pitch_joint: -0.1
    left_knee_joint: 0.3
    left_ankle_pitch_joint: -0.2
    right_hip_pitch_joint: -0.1
    right_knee_joint: 0.3
    right_ankle_pitch_joint: -0.2
    left_shoulder_pitch_joint: 0.2
    left_shoulder_roll_joint: 0.25
    left_elbow_joint: 0.9
    right_shoulder_pitch_joint: 0.2
    right_shoulder_roll_joint: -0.25
    right_elbow_joint: 0.9
# The URDF has no sole or palm frame: the contact points are new frames, the sole centre (middle of
# the foot mesh, 35.4 mm below the ankle roll axis) and the middle of the rubber hand.
end_effectors:
  - {name: left_foot, frame: left_sole, parent: left_ankle_roll_link, offset: [0.038, 0.0, -0.0354],
     contact: point, surface_kinds: [ground, wall]}
  - {name: right_foot, frame: right_sole, parent: right_ankle_roll_link, offset: [0.038, 0.0, -0.0354],
     contact: point, surface_kinds: [ground, wall]}
  - {name: left_hand, frame: left_palm, parent: left_rubber_hand, offset: [0.07, 0.0, 0.0],
     contact: point, surface_kinds: [rail, wall]}
  - {name: right_hand, frame: right_palm, parent: right_rubber_hand, offset: [0.07, 0.0, 0.0],
     contact: point, surface_kinds: [rail, wall]}
collision_spheres:
  - {name: left_knee, frame: left_knee_link, radius: 0.045}
  - {name: right_knee, frame: right_knee_link, radius: 0.045}
  - {name: left_ankle, frame: left_ankle_pitch_link, radius: 0.04, end_effector: left_foot}
  - {name: right_ankle, frame: right_ankle_pitch_link, radius: 0.04, end_effector: right_foot}
meshes: visual
