# Vault (the authors' terrain): get over a 0.65 m box (x 0.35..0.55 m) with the hands pushing on its
# top and the feet on the ground before and behind it; the final configuration is the initial one
# translated 1 m forward (full posture).
robot: talos
environment: vault
goal:
  base_displacement: [1.0, 0.0, 0.0]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3, surfaces: {left_foot: ground, right_foot: ground}}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3, surfaces: {left_foot: ground, right_foot: ground}}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 10
  initial_log_duration: -0.625   # 0.5 s
  log_duration_bounds: [-1.6, -0.35]   # 0.2 .. 0.7 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
trajopt:
  max_solver_iterations: 50
