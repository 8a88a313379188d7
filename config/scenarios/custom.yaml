# Settings for requests with custom surfaces (environment preset ""): start and end standing on
# both feet; any contact combination in between. The request supplies surfaces and goal.
robot: talos
environment: ""
goal:
  base_displacement: [0.5, 0.0, 0.0]
  constrain_full_posture: false
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 6
  initial_log_duration: -0.92   # 0.4 s
  log_duration_bounds: [-1.6, -0.35]   # 0.2 .. 0.7 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
trajopt:
  max_solver_iterations: 50
