# Flat ground only.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8, kind: ground}
