# Flat ground: walk forward with the feet only (codes 0..3: flight, left, right, both).
robot: talos
environment: flat
goal:
  base_displacement: [0.3, 0.0, 0.0]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 4
  initial_log_duration: -0.92   # 0.4 s
  log_duration_bounds: [-1.6, -0.35]
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [0, 1, 2, 3]
trajopt:
  max_solver_iterations: 50
