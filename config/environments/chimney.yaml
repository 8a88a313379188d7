# Chimney (paper Sec. V-B): two vertical walls at y = +-0.5 m with normals pointing inward, mu 0.9,
# standing on a ground plane from which the robot jumps onto the walls.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.9, kind: ground}
  - {name: left_wall, origin: [0.0, 0.5, 4.0], normal: [0.0, -1.0, 0.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 2.0, half_length_v: 4.0, friction: 0.9, kind: wall}
  - {name: right_wall, origin: [0.0, -0.5, 4.0], normal: [0.0, 1.0, 0.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 2.0, half_length_v: 4.0, friction: 0.9, kind: wall}
