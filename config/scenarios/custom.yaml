# Settings for requests with custom surfaces (environment preset ""): start and end standing on
# both feet; any contact combination in between. The request supplies surfaces and goal. The number
# of free phases and their initial duration are derived from the task (core/sizing.py) unless the
# request gives them: a fixed count sized for the default 0.5 m goal starves longer tasks of steps.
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
  free_phases: null   # derived: 2 (swings per foot + 1)
  initial_log_duration: null   # derived: a quarter period of the leg as a pendulum
  log_duration_bounds: [-1.6, -0.35]   # 0.2 .. 0.7 s
  initial_sigma: 1.0
  min_prob: 0.05
  allowed_codes: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14]
trajopt:
  max_solver_iterations: 50
