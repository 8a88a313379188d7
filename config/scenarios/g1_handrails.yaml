# Unitree G1 along a handrail corridor sized for it (config/environments/g1_handrails.yaml): 1.5 m
# forward using feet on the ground and hands on the rails, ending in the initial posture translated.
robot: g1
environment: g1_handrails
goal:
  base_displacement: [1.5, 0.0, 0.0]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 8
  initial_log_duration: -0.92   # 0.4 s
  log_duration_bounds: [-1.6, -0.51]   # 0.2 .. 0.6 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: []   # every code but all four in contact
trajopt:
  max_solver_iterations: 50
