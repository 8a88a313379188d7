# Settings for solo12 requests with custom surfaces (environment preset ""): start and end on four feet;
# any contact combination in between. The request supplies surfaces and goal.
robot: solo12
environment: ""
goal:
  base_displacement: [0.3, 0.0, 0.0]
  constrain_full_posture: false
leading_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
trailing_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 6
  initial_log_duration: -1.6   # 0.2 s
  log_duration_bounds: [-2.3, -1.2]   # 0.1 .. 0.3 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: []
trajopt:
  max_solver_iterations: 50
  fixed_phase_dt: 0.05
