# Handrail corridor (paper Sec. V-A): walk 3 m forward using feet on the ground and hands on the
# rails; the final configuration is the initial one translated (full posture).
robot: talos
environment: handrails
goal:
  base_displacement: [3.0, 0.0, 0.0]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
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
