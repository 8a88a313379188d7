# Talos (PAL Robotics) from example-robot-data. Paths are relative to the example-robot-data
# share directory, which is searched for at run time (see tocsd_ros/core/robot.py).
name: talos
urdf: robots/talos_data/robots/talos_reduced.urdf
srdf: robots/talos_data/srdf/talos.srdf
reference_posture: half_sitting
# Order matters: end-effector i is bit i of a contact code.
end_effectors:
  - {name: left_foot, frame: left_sole_link}
  - {name: right_foot, frame: right_sole_link}
  - {name: left_hand, frame: gripper_left_base_link}
  - {name: right_hand, frame: gripper_right_base_link}
