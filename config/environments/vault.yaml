# Vault (the authors' terrain): a box whose top is at z = 0.65 m between x = 0.35 and 0.55 m, mu 0.8.
# The box is a solid standing on the ground (thickness = its height): no foot, knee or hand passes
# through it. Hands may push on its top, feet only on the ground.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8,
     allowed_end_effectors: [left_foot, right_foot]}
  - {name: box, origin: [0.45, 0.0, 0.65], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.1, half_length_v: 0.5, thickness: 0.65, friction: 0.8,
     allowed_end_effectors: [left_hand, right_hand]}
