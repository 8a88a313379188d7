# A 10 cm step: flat ground, then from x = 0.3 m a solid platform whose top is at z = 0.1 m (1.5 m deep,
# 2 m wide), mu 0.8. Both are walkable (kind ground); the platform's front face is a wall feet must clear.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8, kind: ground}
  - {name: step, origin: [1.05, 0.0, 0.1], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 0.75, half_length_v: 1.0, thickness: 0.1, friction: 0.8, kind: ground}
