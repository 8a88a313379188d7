# Stairs: three steps of 0.1 m rise and 0.3 m going, the last one a 0.6 m deep landing. Each tread
# is a solid down to the ground (thickness = its height), so a toe, an ankle or a knee cannot cut
# through a riser. Feet only (the stairs have no handrail).
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8,
     allowed_end_effectors: [left_foot, right_foot]}
  - {name: step_1, origin: [0.4, 0.0, 0.1], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.15, half_length_v: 0.6, thickness: 0.1, friction: 0.8,
     allowed_end_effectors: [left_foot, right_foot]}
  - {name: step_2, origin: [0.7, 0.0, 0.2], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.15, half_length_v: 0.6, thickness: 0.2, friction: 0.8,
     allowed_end_effectors: [left_foot, right_foot]}
  - {name: step_3, origin: [1.15, 0.0, 0.3], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.3, half_length_v: 0.6, thickness: 0.3, friction: 0.8,
     allowed_end_effectors: [left_foot, right_foot]}
