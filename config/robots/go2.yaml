# Unitree Go2 quadruped from example-robot-data (go2_description). Reference posture from its SRDF.
name: go2
urdf: robots/go2_description/urdf/go2.urdf
srdf: robots/go2_description/srdf/go2.srdf
reference_posture: standing
# Names as in the SRDF (lf/rf/lh/rh). The foot frames sit at the centre of the 22.6 mm foot spheres;
# the contact point is the sphere's lowest point in the standing posture (offset in the foot frame,
# which is tilted with the calf). A point fixed on the sphere ignores its rolling (< 1 cm per 0.4 rad).
end_effectors:
  - {name: lf_foot, frame: lf_contact, parent: FL_foot, offset: [-0.0138, -0.0015, -0.0179],
     contact: point, surface_kinds: [ground]}
  - {name: rf_foot, frame: rf_contact, parent: FR_foot, offset: [-0.0138, 0.0015, -0.0179],
     contact: point, surface_kinds: [ground]}
  - {name: lh_foot, frame: lh_contact, parent: RL_foot, offset: [-0.0138, -0.0015, -0.0179],
     contact: point, surface_kinds: [ground]}
  - {name: rh_foot, frame: rh_contact, parent: RR_foot, offset: [-0.0138, 0.0015, -0.0179],
     contact: point, surface_kinds: [ground]}
collision_spheres:
  - {name: lf_knee, frame: FL_calf, radius: 0.03}
  - {name: rf_knee, frame: FR_calf, radius: 0.03}
  - {name: lh_knee, frame: RL_calf, radius: 0.03}
  - {name: rh_knee, frame: RR_calf, radius: 0.03}
# The visual meshes are Collada (.dae), which the figures do not read; the collision meshes are STL.
meshes: collision
