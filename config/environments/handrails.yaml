# Corridor with two handrails (paper Sec. V-A): rails at y = +-0.5 m, top at z = 0.9 m, 0.02 m wide,
# upward normals, mu 0.8. Surfaces by kind (ground, rail): with Talos' surface_kinds hands may touch
# only the rails, feet only the ground. The rails are solid
# 2 cm x 2 cm bars (thickness 0.02: the top patch extruded downwards): no hand, knee or foot passes through.
surfaces:
  - {name: ground, origin: [0.0, 0.0, 0.0], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 50.0, half_length_v: 50.0, friction: 0.8, kind: ground}
  - {name: left_rail, origin: [2.0, 0.5, 0.9], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 5.0, half_length_v: 0.01, thickness: 0.02, friction: 0.8, kind: rail}
  - {name: right_rail, origin: [2.0, -0.5, 0.9], normal: [0.0, 0.0, 1.0], axis_u: [1.0, 0.0, 0.0],
     half_length_u: 5.0, half_length_v: 0.01, thickness: 0.02, friction: 0.8, kind: rail}
