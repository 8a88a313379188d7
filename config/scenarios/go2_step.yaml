# Unitree Go2 trots up the 10 cm step (config/environments/step.yaml): 0.6 m forward and 0.1 m up,
# all four feet on the platform at the end. Free phases choose among the trot's diagonal pairs
# (lf+rh 9, rf+lh 6) and full support (15), as go2_flat: 10/10 seeds feasible in the first CEM iteration
# with 240 s (docs/results/robots.md). (Every code but 15 left 604 violations after 22 candidates, walking
# codes 6, 7, 9, 11, 13, 14, 15 left 541 after 25 -- measured before surface choice could climb, when
# every candidate's feet ended on the ground under the platform.)
robot: go2
environment: step
goal:
  base_displacement: [0.6, 0.0, 0.1]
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
  log_duration_bounds: [-1.9, -0.92]   # 0.15 .. 0.4 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [6, 9, 15]
trajopt:
  max_solver_iterations: 50
  fixed_phase_dt: 0.05
