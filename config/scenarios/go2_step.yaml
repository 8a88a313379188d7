# Unitree Go2 climbs the 10 cm step (config/environments/step.yaml): 0.75 m forward and 0.1 m up, all
# four feet on the platform at the end. Any gait: every code but all four in contact is sampled.
robot: go2
environment: step
goal:
  base_displacement: [0.75, 0.0, 0.1]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
trailing_phases:
  - {end_effectors: [lf_foot, rf_foot, lh_foot, rh_foot], duration: 0.2}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 8
  initial_log_duration: -1.4   # 0.25 s
  log_duration_bounds: [-2.3, -0.92]   # 0.1 .. 0.4 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: []
trajopt:
  max_solver_iterations: 50
  fixed_phase_dt: 0.05
