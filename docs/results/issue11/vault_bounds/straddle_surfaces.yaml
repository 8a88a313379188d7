# The vault box with the ground split into the parts before and beyond it (a straddle stance: a foot on each).
surfaces:
  - {name: ground_before, origin: [-0.5, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.85, half_length_v: 2.0, friction: 0.8, allowed_end_effectors: [left_foot, right_foot]}
  - {name: ground_after, origin: [1.55, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 1.0, half_length_v: 2.0, friction: 0.8, allowed_end_effectors: [left_foot, right_foot]}
  - {name: box, origin: [0.45, 0.0, 0.65], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.1, half_length_v: 0.5, thickness: 0.65, friction: 0.8,
     allowed_end_effectors: [left_hand, right_hand]}
