# Unitree G1 steps up 10 cm onto a platform (config/environments/step.yaml) with its feet (the hands
# have no surface of their kinds here, so codes using them are not sampled).
robot: g1
environment: step
goal:
  base_displacement: [0.6, 0.0, 0.1]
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
  log_duration_bounds: [-1.6, -0.51]   # 0.2 .. 0.6 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [1, 2, 3]   # left, right, both feet (no flight phase)
trajopt:
  max_solver_iterations: 50
