# Handrail corridor sized for the Unitree G1 (1.3 m tall, shoulders 0.28 m apart): rails at y = +-0.3 m,
# top at z = 0.7 m (hands rest at 0.64 m), solid 2 cm x 2 cm bars, mu 0.8; surfaces by kind.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8, kind: ground}
  - {name: left_rail, origin: [1.5, 0.3, 0.7], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 3.0, half_length_v: 0.01, thickness: 0.02, friction: 0.8, kind: rail}
  - {name: right_rail, origin: [1.5, -0.3, 0.7], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 3.0, half_length_v: 0.01, thickness: 0.02, friction: 0.8, kind: rail}
