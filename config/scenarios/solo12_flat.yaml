# Solo-12 walks 0.2 m forward on flat ground (preset flat) with any gait (every code but all four
# feet in contact), starting and ending on four feet in the initial posture.
robot: solo12
environment: flat
goal:
  base_displacement: [0.2, 0.0, 0.0]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
trailing_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 4
  initial_log_duration: -1.6   # 0.2 s
  log_duration_bounds: [-2.3, -1.2]   # 0.1 .. 0.3 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: []
trajopt:
  max_solver_iterations: 50
  fixed_phase_dt: 0.05
