# Talos with line-contact soles, as the authors' code models them: two 3D forces per sole, at heel and
# toe 16 cm apart along the sole's x axis, so a stance foot carries a moment and its centre of pressure
# moves along the foot. Everything else is talos.yaml. Not the default: on the same candidates the
# search draws, Ipopt converges less often than with point soles (docs/results/robots.md, *Line soles*).
extends: talos
name: talos_line_feet
end_effectors:
  - {name: left_foot, frame: left_sole_link, contact: line, line: {axis: x, half_length: 0.08}, surface_kinds: [ground, wall]}
  - {name: right_foot, frame: right_sole_link, contact: line, line: {axis: x, half_length: 0.08}, surface_kinds: [ground, wall]}
  - {name: left_hand, frame: gripper_left_base_link, contact: point, surface_kinds: [rail, wall]}
  - {name: right_hand, frame: gripper_right_base_link, contact: point, surface_kinds: [rail, wall]}
