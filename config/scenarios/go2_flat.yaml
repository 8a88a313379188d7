# Unitree Go2 trots 0.4 m forward on flat ground (preset flat): free phases choose among the two
# diagonal pairs and full support, starting and ending on four feet in the initial posture.
# Bits: lf_foot 1, rf_foot 2, lh_foot 4, rh_foot 8 -> diagonals lf+rh = 9, rf+lh = 6, all four 15.
robot: go2
environment: flat
goal:
  base_displacement: [0.4, 0.0, 0.0]
  constrain_full_posture: true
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
  allowed_codes: [6, 9, 15]
trajopt:
  max_solver_iterations: 50
  fixed_phase_dt: 0.05
