# Solo-12 quadruped (Open Dynamic Robot Initiative) from example-robot-data (solo_description).
name: solo12
urdf: robots/solo_description/robots/solo12.urdf
srdf: robots/solo_description/srdf/solo.srdf
reference_posture: straight_standing
# The FOOT frames sit at the centre of the foot spheres (12.1 mm above the ground when standing);
# the contact point is the sphere's lowest point in the reference posture (offset in the foot frame).
end_effectors:
  - {name: lf_foot, frame: lf_contact, parent: FL_FOOT, offset: [-0.0086, 0.0, -0.0084],
     contact: point, surface_kinds: [ground]}
  - {name: rf_foot, frame: rf_contact, parent: FR_FOOT, offset: [-0.0086, 0.0, -0.0084],
     contact: point, surface_kinds: [ground]}
  - {name: lh_foot, frame: lh_contact, parent: HL_FOOT, offset: [0.0086, 0.0, -0.0084],
     contact: point, surface_kinds: [ground]}
  - {name: rh_foot, frame: rh_contact, parent: HR_FOOT, offset: [0.0086, 0.0, -0.0084],
     contact: point, surface_kinds: [ground]}
# The URDF carries placeholders (+-10 rad, 1000 N m, 1000 rad/s). Assumed instead: the 2.7 N m peak
# joint torque of the Solo-12 actuator modules (Grimminger et al., RA-L 2020), 25 rad/s, and a hip
# abduction range of +-1.2 rad; flexion joints keep +-pi.
limits:
  effort: {"*": 2.7}
  velocity: {"*": 25.0}
  position: {"*_HAA": [-1.2, 1.2], "*_HFE": [-3.1416, 3.1416], "*_KFE": [-3.1416, 3.1416]}
collision_spheres:
  - {name: lf_knee, frame: FL_LOWER_LEG, radius: 0.02}
  - {name: rf_knee, frame: FR_LOWER_LEG, radius: 0.02}
  - {name: lh_knee, frame: HL_LOWER_LEG, radius: 0.02}
  - {name: rh_knee, frame: HR_LOWER_LEG, radius: 0.02}
meshes: visual
