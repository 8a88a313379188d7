# Stairs: climb three 0.1 m steps onto the landing (base 1.1 m forward, 0.3 m up, full posture at the
# end) with the feet only. No flight phases (code 0): a walk up stairs needs none.
robot: talos
environment: stairs
goal:
  base_displacement: [1.1, 0.0, 0.3]
  constrain_full_posture: true
leading_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3, surfaces: {left_foot: ground, right_foot: ground}}
trailing_phases:
  - {end_effectors: [left_foot, right_foot], duration: 0.3, surfaces: {left_foot: step_3, right_foot: step_3}}
search:
  population_size: 8
  elites: 4
  max_iterations: 5
  free_phases: 8
  initial_log_duration: -0.625   # 0.5 s
  log_duration_bounds: [-1.6, -0.35]   # 0.2 .. 0.7 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [1, 2, 3]
trajopt:
  max_solver_iterations: 50
